"""Training from the command line as a researcher runs it: `tidysim simulate` makes a study,
`tidysim train` / `tidysim models fit` train on it. Every NeatNetConfig field goes through
`--set` (the masking fields as rates), a wrong field lists the valid ones, `--n-test 0` trains
without a held-out summary, and a user vector that carries nothing is said, with what to do."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from model.checkpoint import CHECKPOINT_NAME, METRICS_NAME, TrainedNeatNet
from model.data import MIN_ARRANGEMENTS, own_scenes
from model.train import OWN_SCENE_EPOCHS, masking_preset
from server import crud, model_registry
from server.cli import main
from server.config import get_settings
from server.db import session_scope
from sim_scenes.dataset import save
from sim_scenes.sorting import generate

STUDY = "clitrain"


@pytest.fixture
def simulated(cli_env, tmp_path, monkeypatch, capsys):
    """A simulated study of 8 participants (two real scenes) in the test's database."""
    monkeypatch.setenv("TIDYSIM_DATA_DIR", str(tmp_path / "data"))

    get_settings.cache_clear()
    assert main(["simulate", "--study", STUDY, "--participants", "8", "--scenes", "dining,office", "--seed", "3"]) == 0
    capsys.readouterr()
    yield cli_env
    get_settings.cache_clear()


def train(tmp_path, *extra: str) -> int:
    return main(["train", "--study", STUDY, "--epochs", "30", "--out", str(tmp_path / "run"), "--no-progress", *extra])


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_train_with_no_test_users_trains_and_says_there_is_no_heldout_summary(simulated, tmp_path, capsys) -> None:
    assert train(tmp_path, "--n-test", "0") == 0
    out = capsys.readouterr().out
    assert "no held-out test users (--n-test 0): no held-out summary" in out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["heldout"] is None and summary["train_users"] == 8
    assert TrainedNeatNet.read_checkpoint(tmp_path / "run" / CHECKPOINT_NAME)["meta"]["split"]["test"] == []


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_user_vector_that_carries_nothing_is_said_and_one_that_does_is_not(simulated, tmp_path, capsys) -> None:
    """A KL weight of 20 squeezes every user's posterior onto the prior (u carries nothing): the
    per-dimension KL is in metrics.jsonl's last row, the checkpoint's meta and summary.json, and
    `tidysim train` warns with what to do. With a weak KL weight it carries something: no warning."""
    assert train(tmp_path, "--n-test", "1", "--beta", "20") == 0
    captured = capsys.readouterr()
    assert "warning: the user vector carries nothing" in captured.out and "more scenes" in captured.err
    last = json.loads((tmp_path / "run" / METRICS_NAME).read_text().splitlines()[-1])
    assert last["epoch"] == 30 and len(last["user_kl"]) == 2 and max(last["user_kl"]) < 0.05
    meta = TrainedNeatNet.read_checkpoint(tmp_path / "run" / CHECKPOINT_NAME)["meta"]
    assert meta["user_kl"]["collapsed"] is True and meta["user_kl"]["per_dimension"] == last["user_kl"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["user_kl"]["collapsed"] is True

    carries = ["train", "--study", STUDY, "--epochs", "30", "--out", str(tmp_path / "carries"), "--no-progress"]
    assert main([*carries, "--n-test", "1", "--beta", "0.001"]) == 0
    captured = capsys.readouterr()
    assert "user vector: KL per latent dimension" in captured.out and "warning" not in captured.out + captured.err
    kl = TrainedNeatNet.read_checkpoint(tmp_path / "carries" / CHECKPOINT_NAME)["meta"]["user_kl"]
    assert kl["collapsed"] is False and max(kl["per_dimension"]) >= 0.05 and kl["warning"] is None


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_models_fit_sets_every_neatnet_field_and_warns_of_a_collapsed_user_vector(
    simulated, client: TestClient, admin: dict, tmp_path, capsys
) -> None:
    """`--set node_masking=0.1` (a rate: the new-object preset with it) and any other field; the
    version's metrics keep the KL, which the dashboard's model page reads; a collapsed user
    vector is warned of; a field NeatNetConfig has not is a CLI error listing the valid ones."""
    fit = ["models", "fit", "--study", STUDY, "--method", "NeatNet", "--epochs", "20", "--test", "1"]
    assert main([*fit, "--set", "node_masking=0.05", "--set", "scene_masking=0.2", "--set", "beta=20"]) == 0
    captured = capsys.readouterr()
    assert "fitted NeatNet" in captured.out and "warning: the user vector carries nothing" in captured.out
    versions = client.get(f"/api/studies/{STUDY}/models", headers=admin).json()
    metrics = versions[-1]["metrics"]
    assert metrics["settings"] == {"node_masking": 0.05, "scene_masking": 0.2, "beta": 20}
    assert metrics["user_kl"]["collapsed"] is True and "more scenes" in metrics["user_kl"]["warning"]

    with session_scope(simulated) as session:
        row = model_registry.get_version(session, crud.get_study(session, STUDY), versions[-1]["version"])
        config = model_registry.load_version(session, row).trained.config
    assert (config.node_masking, config.scene_masking, config.beta) == (0.05, 0.2, 20)
    assert (config.lr, config.batch_users, config.latent_fit_steps) == (0.12, 6, 0)  # the new-object preset
    assert not config.observed_input  # shared scenes: the paper's decoder

    assert main(["models", "fit", "--study", STUDY, "--method", "NeatNet", "--set", "node_masking=1.5"]) == 2
    assert "node_masking is a masking rate" in capsys.readouterr().err
    assert main(["models", "fit", "--study", STUDY, "--method", "NeatNet", "--set", "node_mask=0.1"]) == 2
    err = capsys.readouterr().err
    assert "'node_mask=0.1'" in err and "node_masking" in err and "latent_dim" in err and "Traceback" not in err


def test_an_own_scene_study_trains_the_decoder_that_sees_the_observed_objects(tmp_path, capsys) -> None:
    """A sorting study's file (each participant a scene of their own) trained from the CLI: the
    decoder conditions on the observed objects, names in parts, and the CLI says why; `--set
    observed_input=false` keeps the paper's decoder (and a study of shared scenes keeps it, above)."""
    path = tmp_path / "sorting.json"
    save(generate(participants=16, test=4, seed=5).dataset, path)
    configs = []
    for run, extra in (("own", []), ("paper", ["--set", "observed_input=false", "--epochs", "2"])):
        out = tmp_path / run
        assert main(["train", "--data", str(path), "--out", str(out), "--no-progress", *extra]) == 0
        configs.append(TrainedNeatNet.read_checkpoint(out / CHECKPOINT_NAME)["config"])
        said = capsys.readouterr().out
        assert ("decoder: places from the objects observed" in said and "a scene of their own" in said) == (not extra)
        assert (f"epochs: {OWN_SCENE_EPOCHS}, not the paper's 2000" in said) == (not extra)
    assert [(c["observed_input"], c["word_parts"], c["epochs"]) for c in configs] == [
        (True, True, OWN_SCENE_EPOCHS),
        (False, False, 2),
    ]


def test_an_own_scene_study_trains_fewer_epochs_unless_told() -> None:
    own = dict.fromkeys([f"s{i}" for i in range(MIN_ARRANGEMENTS)], 1)
    assert masking_preset("real", False, False, {}, own).epochs == OWN_SCENE_EPOCHS
    assert masking_preset("real", False, False, {"observed_input": True}, own).epochs == OWN_SCENE_EPOCHS
    assert masking_preset("real", False, False, {"epochs": 40}, own).epochs == 40
    assert masking_preset("real", False, False, {"observed_input": False}, own).epochs == 2000  # the paper's decoder
    assert masking_preset("real", False, False, {}, {"dining": 8, "office": 8}).epochs == 2000  # shared scenes


def test_own_scenes_needs_most_arrangements_on_scenes_of_their_own() -> None:
    assert own_scenes(dict.fromkeys([f"s{i}" for i in range(MIN_ARRANGEMENTS)], 1))
    assert not own_scenes({"dining": 8, "office": 8})  # shared scenes, however few participants
    assert not own_scenes({"a": 1, "b": 1, "c": 2})  # too few scenes to tell
    assert not own_scenes({**dict.fromkeys([f"s{i}" for i in range(MIN_ARRANGEMENTS)], 1), "dining": 40})
