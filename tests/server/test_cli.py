"""The tidysim command: db, keys, export identical to REST, import, clear errors."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from server.cli import main
from server.config import get_settings
from sim_scenes.dataset import save
from sim_scenes.sorting import generate
from tests.server.test_research_api import finish_participant


@pytest.fixture
def cli_env(settings, monkeypatch):
    monkeypatch.setenv("TIDYSIM_DATABASE_URL", settings.database_url)
    get_settings.cache_clear()
    yield settings
    get_settings.cache_clear()


def test_export_matches_rest_byte_for_byte(cli_env, client: TestClient, admin: dict, study: str, tmp_path, capsys) -> None:
    finish_participant(client, study, "A")
    for fmt in ("json", "csv"):
        out = tmp_path / f"export.{fmt}"
        assert main(["export", "--study", study, "--format", fmt, "--out", str(out)]) == 0
        assert out.read_text() == client.get(f"/api/studies/{study}/export?format={fmt}", headers=admin).text


def test_import_then_export_round_trips(cli_env, client: TestClient, admin: dict, study: str, tmp_path) -> None:
    finish_participant(client, study, "A")
    original = client.get(f"/api/studies/{study}/export", headers=admin).json()
    source = tmp_path / "d.json"
    source.write_text(json.dumps(original).replace('"p_', '"q_'))
    assert main(["import", str(source), "--study", "again"]) == 0
    out = tmp_path / "again.json"
    assert main(["export", "--study", "again", "--out", str(out)]) == 0
    expected = json.loads(source.read_text())
    expected["study"]["name"] = "again"
    assert json.loads(out.read_text()) == expected


def test_import_errors_are_clear(cli_env, tmp_path, capsys) -> None:
    assert main(["import", str(tmp_path / "missing.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {"format": "tidysim-dataset", "version": 1, "study": {"name": "x", "scenes": ["a"]}, "scenes": [], "participants": []}
        )
    )
    assert main(["import", str(bad)]) == 2
    assert "not a valid TidySim dataset" in capsys.readouterr().err
    assert main(["export", "--study", "nosuch"]) == 2
    assert "no study named 'nosuch'" in capsys.readouterr().err


def test_import_of_bad_records_exits_2_naming_the_record(
    cli_env, client: TestClient, admin: dict, study: str, tmp_path, capsys
) -> None:
    """Two participants with one external id are a clear error naming the record, not a raw
    IntegrityError with the rows' parameters; an off-surface placement is refused, exit status 2."""
    finish_participant(client, study, "A")
    finish_participant(client, study, "B")
    data = json.loads(client.get(f"/api/studies/{study}/export", headers=admin).text.replace('"p_', '"q_'))
    data["participants"][1]["external_id"] = "A"
    source = tmp_path / "twins.json"
    source.write_text(json.dumps(data))
    assert main(["import", str(source), "--study", "twins"]) == 2
    err = capsys.readouterr().err
    assert "same external_id" in err and "IntegrityError" not in err and "[SQL" not in err
    data["participants"][1]["external_id"] = "B2"
    data["participants"][1]["arrangements"][0]["placements"][0]["x"] = 0.7  # abstract_1 is 1.2 m wide
    source.write_text(json.dumps(data))
    assert main(["import", str(source), "--study", "twins"]) == 2
    err = capsys.readouterr().err
    assert f"participant {data['participants'][1]['id']!r}" in err and "outside the surface" in err
    assert main(["export", "--study", "twins"]) == 2  # nothing was stored


def test_import_of_an_own_scene_study_says_to_train_from_the_file(
    cli_env, client: TestClient, admin: dict, study: str, tmp_path, capsys
) -> None:
    """A sorting study's file (each participant a scene of their own) cannot be a study of the
    database, whose participants all arrange its scenes: the error says so and what to run
    instead, and names a few of the missing scenes, not all; a shared-scene study's finished
    participant with a scene missing gets the plain error."""
    source = tmp_path / "sorting.json"
    save(generate(participants=10, test=2, seed=1).dataset, source)
    assert main(["import", str(source)]) == 2
    err = capsys.readouterr().err
    assert "is finished but has not submitted" in err and "and 6 more" in err
    assert "a scene of their own (12 scenes)" in err and "tidysim train --data FILE" in err
    assert main(["export", "--study", "sorting-1"]) == 2  # nothing was stored

    finish_participant(client, study, "A")
    data = json.loads(client.get(f"/api/studies/{study}/export", headers=admin).text.replace('"p_', '"q_'))
    data["participants"][0]["arrangements"].pop()
    source.write_text(json.dumps(data))
    assert main(["import", str(source), "--study", "shared"]) == 2
    err = capsys.readouterr().err
    assert "is finished but has not submitted" in err and "of their own" not in err


def test_resume_link_from_the_cli(cli_env, client: TestClient, study: str, capsys) -> None:
    pid = finish_participant(client, study, "A")
    assert main(["admin", "resume-link", study, pid]) == 0
    out = capsys.readouterr()
    url = out.out.strip()
    assert url.startswith(f"http://127.0.0.1:8000/study/{study}?resume=") and "one-time link" in out.err
    redeemed = client.post("/api/handoff/redeem", json={"kind": "resume", "ticket": url.split("resume=")[1]})
    me = client.get("/api/participant/me", headers={"Authorization": f"Bearer {redeemed.json()['token']}"}).json()
    assert me["participant_id"] == pid and me["state"] == "finished"
    assert main(["admin", "resume-link", study, "p_nobody"]) == 2
    assert "no participant 'p_nobody'" in capsys.readouterr().err


def test_create_and_revoke_key(cli_env, client: TestClient, capsys) -> None:
    assert main(["admin", "create-key", "alice"]) == 0
    key = capsys.readouterr().out.strip()
    assert key.startswith("tsk_") and client.get("/api/studies", headers={"Authorization": f"Bearer {key}"}).status_code == 200
    assert main(["admin", "revoke-key", "alice"]) == 0
    assert client.get("/api/studies", headers={"Authorization": f"Bearer {key}"}).status_code == 401
    assert main(["admin", "revoke-key", "alice"]) == 2


def test_db_commands(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("TIDYSIM_DATABASE_URL", f"sqlite:///{tmp_path / 'fresh.db'}")
    monkeypatch.setenv("TIDYSIM_AUTO_UPGRADE", "false")
    get_settings.cache_clear()
    assert main(["studies"]) == 2
    assert "tidysim db upgrade" in capsys.readouterr().err
    assert main(["db", "upgrade"]) == 0 and main(["db", "current"]) == 0
    assert "(run" not in capsys.readouterr().out
    get_settings.cache_clear()
