"""A training shows its progress while it runs: metrics.jsonl lines at the chosen interval, written
through to the file as they come, and a progress bar with loss and learning rate - through
`model.train`, the Method interface and `tidysim train`."""

from __future__ import annotations

import json

import pytest

import model.trainer
from model.checkpoint import METRICS_NAME
from model.experiments.data import StudyData
from model.methods import get_method
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from server.cli import main
from sim_scenes.dataset import save
from sim_scenes.simulated import simulate_dataset


@pytest.fixture(scope="module")
def tiny():
    return simulate_dataset("tiny", ["abstract_1"], 8, seed=4)[0]


def epochs_in(path) -> list[int]:
    return [json.loads(line)["epoch"] for line in path.read_text().splitlines()]


def test_metrics_lines_come_at_the_interval_and_are_readable_while_training(tiny, tmp_path, monkeypatch):
    metrics = tmp_path / "run" / METRICS_NAME
    seen: dict[int, list[int]] = {}
    run_epoch = model.trainer.Trainer.run_epoch

    def watched(self):  # what a reader of the file sees before each epoch
        seen[self.epoch] = epochs_in(metrics) if metrics.exists() else []
        return run_epoch(self)

    monkeypatch.setattr(model.trainer.Trainer, "run_epoch", watched)
    config = NeatNetConfig.preset("abstract", epochs=7)
    train(tiny, TrainConfig(config, out_dir=tmp_path / "run", metrics_every=3, n_test=1, checkpoint_every=100))
    assert epochs_in(metrics) == [3, 6, 7]  # every 3rd epoch and the last
    assert seen[4] == [3] and seen[6] == [3, 6]  # on disk before the checkpoint at the end


def test_metrics_interval_must_be_positive():
    with pytest.raises(ValueError, match="metrics_every must be at least 1"):
        TrainConfig(metrics_every=0)


def test_method_api_shows_a_progress_bar_and_writes_metrics(tiny, tmp_path, capsys):
    ids = [p.id for p in tiny.participants]
    training = StudyData(tiny, ids[:6], ids[6:]).training(["abstract_1"])
    method = get_method("NeatNet", overrides={"epochs": 4}, out_dir=str(tmp_path / "fit"), progress=True, metrics_every=2)
    method.fit(training)
    bar = capsys.readouterr().err
    last = method.history[-1]
    assert "NeatNet" in bar and "4/4" in bar and f"loss={last['loss']:.4f}" in bar and f"lr={last['lr']:.3g}" in bar
    assert epochs_in(tmp_path / "fit" / METRICS_NAME) == [2, 4]


def test_cli_metrics_every(tiny, tmp_path, capsys):
    save(tiny, tmp_path / "tiny.json")
    out = tmp_path / "cli"
    data = str(tmp_path / "tiny.json")
    assert main(["train", "--data", data, "--epochs", "5", "--metrics-every", "2", "--n-test", "1", "--out", str(out)]) == 0
    assert epochs_in(out / METRICS_NAME) == [2, 4, 5]
    assert "loss=" in capsys.readouterr().err  # the bar is on by default
