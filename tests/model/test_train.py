"""Training NeatNet: it learns (held-out users beat Mean-Position), it is seeded, checkpoints are
self-describing and resume exactly, and `tidysim train` works from a file and from the database."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model.checkpoint import CHECKPOINT_NAME, METRICS_NAME, TrainedNeatNet, predict_positions
from model.data import Target
from model.evaluation import heldout_summary, participant_examples, position_errors
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from model.user_space import separation
from server.cli import main
from server.config import get_settings
from sim_scenes.dataset import save
from sim_scenes.simulated import save_truth, simulate_dataset


@pytest.fixture(scope="module")
def dining40():
    """40 simulated participants (default population: 12 % left-handed) arranging the dining table."""
    return simulate_dataset("dining40", ["dining"], 40, seed=0)


@pytest.fixture(scope="module")
def tiny():
    """10 participants, abstract_1 only (feature vectors, no word embeddings): quick runs."""
    return simulate_dataset("tiny", ["abstract_1"], 10, seed=4)[0]


def weights(trained: TrainedNeatNet) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in trained.model.state_dict().items()}


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


def handedness_mean_error_cm(dataset, truth, train_ids, test_ids) -> float:
    """A stronger baseline than Mean-Position that knows the simulated truth: each object's mean
    position among the training users of the test user's own handedness."""
    hand = {pid: truth.profiles[ext].handedness for pid, ext in truth.by_participant_id().items()}
    sums: dict[tuple[str, str], list[np.ndarray]] = {}
    for pid in train_ids:
        for ex in participant_examples(dataset, pid, ["dining"]):
            for p in ex.placements:
                sums.setdefault((hand[pid], p.object), []).append(np.array([p.x, p.y]))
    errors = [
        np.linalg.norm(np.mean(sums[(hand[pid], p.object)], axis=0) - [p.x, p.y])
        for pid in test_ids
        for ex in participant_examples(dataset, pid, ["dining"])
        for p in ex.placements
    ]
    return 100 * float(np.mean(errors))


def test_short_training_predicts_heldout_users_better_than_mean_position(dining40):
    dataset, truth = dining40
    result = train(dataset, TrainConfig(NeatNetConfig.preset("real", epochs=300), seed=0))
    summary = heldout_summary(result.model, dataset)
    assert summary["test_users"] == 8 and len(result.split.train) == 32
    # measured: NeatNet 3.9 cm, Mean-Position 11.5 cm, NeatNet with u = 0 12.8 cm, the
    # handedness-aware mean 6.4 cm. With the KL weighed per user (kl_reduction="per_user", posterior
    # collapse: u encodes handedness only) NeatNet was 8.2 cm and fails the last assertion.
    assert summary["neatnet_cm"] < 0.5 * summary["mean_position_cm"]
    assert summary["neatnet_cm"] < 0.5 * summary["no_prefs_cm"]  # the user vector is what does it
    assert summary["neatnet_cm"] < 0.75 * handedness_mean_error_cm(dataset, truth, result.split.train, result.split.test)
    # different users get different arrangements (the per-user KL weighting gave near-identical ones)
    scene = dataset.scene("dining")
    spoons = [
        predict_positions(result.model, participant_examples(dataset, pid, ["dining"]), [Target(scene)])[0]["spoon"].x
        for pid in result.split.test
    ]
    assert max(spoons) - min(spoons) > 0.05  # metres


def test_same_seed_same_result_and_another_seed_differs(tiny):
    config = NeatNetConfig.preset("abstract", epochs=3)
    a = train(tiny, TrainConfig(config, seed=1))
    b = train(tiny, TrainConfig(config, seed=1))
    c = train(tiny, TrainConfig(config, seed=2))
    assert_same_weights(weights(a.model), weights(b.model))
    assert a.history == b.history
    assert weights(a.model)["extractor.0.weight"].ne(weights(c.model)["extractor.0.weight"]).any()


@pytest.mark.parametrize("observed_input", [False, True], ids=["paper", "context"])
def test_resume_continues_exactly_as_an_uninterrupted_run(tiny, tmp_path, observed_input):
    # masking on, so every random stream (permutation, noise, masks, reparametrisation) is exercised;
    # with the context, its observed subsets too
    config = NeatNetConfig.preset("abstract", epochs=6, node_masking=True, scene_masking=True, observed_input=observed_input)
    straight = train(tiny, TrainConfig(config, seed=3, out_dir=tmp_path / "straight"))
    half = train(tiny, TrainConfig(config, seed=3, out_dir=tmp_path / "resumed", epochs=3))
    assert half.model.meta["epoch"] == 3
    resumed = train(tiny, TrainConfig(resume=half.checkpoint, out_dir=tmp_path / "resumed", epochs=6))
    assert_same_weights(weights(straight.model), weights(resumed.model))
    assert resumed.history == straight.history
    rows = [json.loads(line) for line in (tmp_path / "resumed" / METRICS_NAME).read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["loss"] for r in rows] == [r["loss"] for r in straight.history]


def test_resume_refuses_another_dataset(tiny, tmp_path):
    first = train(tiny, TrainConfig(NeatNetConfig.preset("abstract", epochs=1), out_dir=tmp_path))
    other = simulate_dataset("tiny", ["abstract_1"], 10, seed=5)[0]
    with pytest.raises(ValueError, match="another dataset"):
        train(other, TrainConfig(resume=first.checkpoint, epochs=2))


def test_checkpoint_is_self_describing_and_loads_weights_only(tiny, tmp_path):
    result = train(tiny, TrainConfig(NeatNetConfig.preset("abstract", epochs=2, latent_dim=3), seed=7, out_dir=tmp_path))
    payload = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert payload["format"] == "tidysim-neatnet"
    assert payload["config"]["latent_dim"] == 3 and payload["config"]["epochs"] == 2
    meta = payload["meta"]
    assert meta["dataset_hash"] == tiny.content_hash()
    assert meta["scenes"] == ["abstract_1"] and meta["seed"] == 7 and meta["epoch"] == 2
    assert sorted(meta["split"]["train"] + meta["split"]["test"]) == sorted(p.id for p in tiny.participants)
    assert meta["code_version"] and meta["torch_version"] == torch.__version__
    assert set(payload["normaliser"]["centres"]) == {"abstract_1"}
    assert payload["embeddings"]["source"]  # where word vectors come from (none needed here)
    assert payload["training"]["optimizer"]["state"]  # momentum: resumable
    loaded = TrainedNeatNet.from_checkpoint(tmp_path / CHECKPOINT_NAME)
    assert_same_weights(weights(loaded), weights(result.model))
    errors = position_errors(result.model, tiny, result.split.test)
    assert errors.size and (position_errors(loaded, tiny, result.split.test) == errors).all()


def test_cli_train_from_file_writes_checkpoint_metrics_summary_and_latent_plot(tmp_path, capsys):
    dataset, truth = simulate_dataset("clistudy", ["dining", "abstract_1"], 12, seed=2)
    save(dataset, tmp_path / "clistudy.json")
    save_truth(truth, tmp_path / "clistudy.truth.json")
    out = tmp_path / "run"
    options = "--epochs 3 --n-test 3 --lr 0.05 --latent-dim 2 --beta 0.02 --batch-users 3 --seed 4 --plot-latent --no-progress"
    argv = ["train", "--data", str(tmp_path / "clistudy.json"), "--out", str(out), *options.split()]
    argv += ["--set", 'position_noise={"dining": 0.03}']
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "Mean-Position" in text and "handedness" in text and "grouping" in text
    config = TrainedNeatNet.read_checkpoint(out / CHECKPOINT_NAME)["config"]
    assert (config["lr"], config["latent_dim"], config["beta"], config["batch_users"]) == (0.05, 2, 0.02, 3)
    assert config["position_noise"] == {"dining": 0.03}
    rows = [json.loads(line) for line in (out / METRICS_NAME).read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3] and {"loss", "recon", "kl", "lr", "seconds"} <= rows[0].keys()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["heldout"]["test_users"] == 3
    assert {"handedness", "grouping"} <= set(summary["latent"]["separation"])  # + the other varying factors
    assert (out / "latent.png").read_bytes()[:4] == b"\x89PNG"
    # resume to 5 epochs through the CLI
    resume = ["--resume", str(out / CHECKPOINT_NAME), "--epochs", "5", "--out", str(out), "--no-progress"]
    assert main(["train", "--data", str(tmp_path / "clistudy.json"), *resume]) == 0
    assert len((out / METRICS_NAME).read_text().splitlines()) == 5


def test_cli_errors_are_clear(tmp_path, capsys):
    dataset, _ = simulate_dataset("err", ["abstract_1"], 4, seed=0)
    save(dataset, tmp_path / "err.json")
    assert main(["train", "--data", str(tmp_path / "err.json"), "--scenes", "kitchen", "--no-progress"]) == 2
    assert "kitchen" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "missing.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "err.json"), "--set", "nonsense=1"]) == 2
    assert "FIELD=VALUE" in capsys.readouterr().err


def test_cli_train_from_the_database(tmp_path, monkeypatch, capsys):
    dataset, _ = simulate_dataset("dbstudy", ["abstract_1"], 6, seed=1)
    save(dataset, tmp_path / "db.json")
    monkeypatch.setenv("TIDYSIM_DATABASE_URL", f"sqlite:///{tmp_path / 'tidysim.db'}")
    monkeypatch.setenv("TIDYSIM_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    try:
        assert main(["import", str(tmp_path / "db.json")]) == 0
        assert main(["train", "--study", "dbstudy", "--epochs", "2", "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    finally:
        get_settings.cache_clear()
    meta = TrainedNeatNet.read_checkpoint(tmp_path / "run" / CHECKPOINT_NAME)["meta"]
    assert meta["source"] == "study dbstudy" and meta["dataset_hash"] == dataset.content_hash()


def test_separation_figures_on_hand_made_points():
    apart = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [5.0, 5.0], [5.1, 5.0], [5.0, 5.1]])
    split = separation(apart, ["a", "a", "a", "b", "b", "b"])
    assert split["accuracy"] == split["knn_accuracy"] == 1.0 and split["silhouette"] > 0.9
    assert split["majority"] == 0.5 and split["counts"] == {"a": 3, "b": 3}
    # labels that alternate along a line: no separation
    line = np.array([[float(i), 0.0] for i in range(8)])
    mixed = separation(line, ["a", "b"] * 4)
    assert mixed["silhouette"] < 0.1 and mixed["knn_accuracy"] <= 0.5
