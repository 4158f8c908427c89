"""`tidysim simulate` end to end: simulated participants go through the participant REST API
into the database, and the study's export equals what the generator produced."""

from __future__ import annotations

from pathlib import Path

import pytest

from server import crud
from server.cli import main
from server.client import Client
from server.config import Settings
from server.datasets import export_study
from server.db import session_scope, upgrade
from server.simulate_commands import SimulateError, simulate_via_api
from sim_scenes.catalog import PAPER_SCENES
from sim_scenes.dataset import Dataset, load
from sim_scenes.simulated import load_truth, simulate_dataset

PAPER = list(PAPER_SCENES)


def _placements(dataset: Dataset) -> dict[tuple[str, str], list[str]]:
    """(external id, scene) -> the submitted placements, order-independent."""
    return {
        (p.external_id, a.scene): sorted(pl.model_dump_json() for pl in a.placements)
        for p in dataset.participants
        for a in p.arrangements
    }


def _assert_export_matches_generator(exported: Dataset, study: str, n: int, seed: int, truth_path: Path) -> None:
    generated, _ = simulate_dataset(study, PAPER, n, seed)
    assert _placements(exported) == _placements(generated)
    assert all(p.simulated and p.state == "finished" for p in exported.participants)
    assert all(a.state == "submitted" and a.revision == 3 for p in exported.participants for a in p.arrangements)
    assert exported.study.scenes == PAPER
    truth = load_truth(truth_path)
    assert truth.participant_ids == {p.external_id: p.id for p in exported.participants}
    assert set(truth.profiles) == {p.external_id for p in exported.participants}


def test_simulate_75_participants_in_process_lands_in_the_database(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sim.db'}"
    upgrade(url)
    truth_path = tmp_path / "truth.json"
    argv = ["--database-url", url, "simulate", "--study", "sim75", "--participants", "75", "--seed", "0"]
    argv += ["--truth", str(truth_path)]
    assert main(argv) == 0
    with session_scope(Settings(database_url=url)) as session:
        exported = export_study(session, "sim75")
    assert len(exported.participants) == 75
    _assert_export_matches_generator(exported, "sim75", 75, 0, truth_path)


def test_simulate_can_export_the_dataset_with_the_truth_beside_it(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sim.db'}"
    upgrade(url)
    out = tmp_path / "data" / "small.json"
    argv = ["--database-url", url, "simulate", "--study", "small", "--participants", "3", "--seed", "5", "--export", str(out)]
    assert main(argv) == 0
    _assert_export_matches_generator(load(out), "small", 3, 5, tmp_path / "data" / "small.truth.json")


def test_simulate_against_a_running_server_with_a_researcher_key(
    live_server, researcher_key: str, settings: Settings, tmp_path: Path
) -> None:
    truth_path = tmp_path / "truth.json"
    argv = ["simulate", "--study", "remote", "--participants", "4", "--seed", "2", "--url", live_server.url]
    argv += ["--key", researcher_key, "--truth", str(truth_path), "--export", str(tmp_path / "remote.json")]
    assert main(argv) == 0
    with session_scope(settings) as session:
        exported = export_study(session, "remote")
    _assert_export_matches_generator(exported, "remote", 4, 2, truth_path)
    assert load(tmp_path / "remote.json") == exported


def test_simulate_into_a_study_that_does_not_exist_remotely_says_so(
    live_server, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv = ["simulate", "--study", "missing", "--participants", "2", "--url", live_server.url]
    argv += ["--truth", str(tmp_path / "t.json")]
    assert main(argv) == 2
    assert "enrol sim-0001: HTTP 404" in capsys.readouterr().err
    assert not (tmp_path / "t.json").exists()


def test_simulating_twice_enrols_the_same_participants_again(client, settings: Settings, researcher_key: str) -> None:
    """Re-running into the same study finds the participants (by external id) already done
    and stops with a message instead of storing anything twice."""

    with session_scope(settings) as session:
        crud.ensure_study(session, "again", ["dining"], title="again")
    truth = simulate_via_api(Client(client), "again", 2, seed=1, key=researcher_key)
    assert len(truth.participant_ids) == 2
    with pytest.raises(SimulateError, match="sim-0001 has already taken part in study 'again'"):
        simulate_via_api(Client(client), "again", 2, seed=1, key=researcher_key)
    with session_scope(settings) as session:
        assert len(export_study(session, "again").participants) == 2
