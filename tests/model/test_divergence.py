"""Training does not diverge: the gradient clip that fixes the node-masking NaN, and the guard that
stops a run whose loss is no longer finite."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
import torch

from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.dataset import Dataset
from sim_scenes.simulated import simulate_dataset
from tests.model.conftest import make_toy_dataset
from tests.model.test_neatnet import toy_trainer

SIM75 = Path(__file__).resolve().parents[2] / "results" / "sim75"


def test_clip_factor_equals_torch_clip_grad_norm():
    trainer = toy_trainer(make_toy_dataset(n_users=8, scenes=("abstract_1",)), grad_clip=0.05)
    batch, target, weights, kl_weight = trainer.epoch_batches()[0]
    trainer.flat.grad.zero_()
    trainer.model.loss_terms(batch, target, weights, kl_weight)[0].backward()
    expected = trainer.flat.grad.clone()
    assert float(expected.norm()) > 0.05  # the clip has work to do
    reference = torch.nn.Parameter(torch.zeros_like(expected))
    reference.grad = expected.clone()
    torch.nn.utils.clip_grad_norm_([reference], max_norm=0.05)
    trainer.flat.grad.mul_(trainer.clip_factor())  # as run_epoch applies it
    torch.testing.assert_close(trainer.flat.grad, reference.grad)


def test_the_node_masking_run_that_diverged_stays_finite():
    """The benchmark run that hit NaN (seed 0's new-object network: dining, node-masking preset,
    lr 0.12, the seed-0 split; the paper's decoder, as it was run) diverges at epoch 30 without the
    clip and trains with it."""
    dataset = Dataset.model_validate_json(gzip.decompress((SIM75 / "data" / "sim75.json.gz").read_bytes()))
    train_ids = json.loads((SIM75 / "seed0" / "results.json").read_text())["split"]["train"]
    run = TrainConfig(scenes=["dining"], train_ids=train_ids, seed=0, epochs=40)
    unclipped = NeatNetConfig.preset("real", node_masking=True, grad_clip=None, observed_input=False)
    with pytest.raises(FloatingPointError, match="loss became nan at epoch 30"):
        train(dataset, TrainConfig(**{**run.__dict__, "neatnet": unclipped}))
    result = train(
        dataset, TrainConfig(**{**run.__dict__, "neatnet": NeatNetConfig.preset("real", node_masking=True, observed_input=False)})
    )
    assert len(result.history) == 40
    assert all(torch.isfinite(torch.tensor(row["loss"])) for row in result.history)
    assert result.history[-1]["loss"] < result.history[0]["loss"]


def test_a_run_whose_loss_is_not_finite_stops_with_a_clear_error():
    dataset = simulate_dataset("nan", ["abstract_1"], 6, seed=0)[0]
    config = NeatNetConfig.preset("abstract", lr=1e4, grad_clip=None)
    with pytest.raises(FloatingPointError, match="loss became (nan|inf) at epoch"):
        train(dataset, TrainConfig(config, epochs=50, n_test=1))
