"""Example shrinkage (NeatNetConfig.example_shrinkage; docs/model.md, "Abstract scenes", point 4):
a prediction of a scene the user gave an example of moves from the decoded scene towards the
example by the James-Stein gain, from the placement noise training estimated on its own users."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.checkpoint import TrainedNeatNet, predict_positions
from model.data import Target
from model.evaluation import participant_examples
from model.neatnet import NeatNetConfig, shrinkage_gain
from model.train import TrainConfig, train
from sim_scenes.simulated import simulate_dataset


def test_the_gain_is_positive_part_james_stein():
    squared = torch.tensor([18.0, 1800.0, 10.0, 5.0, 3.0, 0.0])
    freedom = torch.tensor([18.0, 18.0, 18.0, 18.0, 2.0, 18.0])
    noise = torch.tensor([1.0, 1.0, 1.0, float("nan"), 1.0, 1.0])
    gain = shrinkage_gain(squared, freedom, noise).tolist()
    assert gain[0] == pytest.approx(2 / 18)  # a residual of pure noise: nearly the decode
    assert gain[1] == pytest.approx(1 - 16 / 1800)  # far beyond the noise: nearly the example
    assert gain[2] == 0.0  # below the noise: the decode
    assert gain[3] == 0.0  # no noise estimate for the scene: the decode
    assert gain[4] == 1.0  # two degrees of freedom: no shrinkage, the example (James-Stein needs three)
    assert gain[5] == 0.0  # nothing left to explain


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    dataset, _ = simulate_dataset("shrink", ["abstract_1"], 12, seed=3)
    out = tmp_path_factory.mktemp("shrink")
    result = train(dataset, TrainConfig(NeatNetConfig.preset("abstract", epochs=20), seed=0, out_dir=out))
    return dataset, result, out


def test_training_estimates_the_noise_of_its_users_examples_and_keeps_it(tiny):
    dataset, result, out = tiny
    noise = result.model.config.example_noise
    assert list(noise) == ["abstract_1"] and noise["abstract_1"] > 0
    stored = TrainedNeatNet.from_checkpoint(out / "checkpoint.pt", "cpu")
    assert stored.config.example_noise == noise


def predicted_xy(trained: TrainedNeatNet, examples, scene, **config) -> np.ndarray:
    original = trained.model.config
    trained.model.config = original.replace(**config)
    try:
        poses = predict_positions(trained, examples, [Target(scene)])[0]
    finally:
        trained.model.config = original
    return np.array([(poses[o].x, poses[o].y) for o in scene.object_ids])


def test_a_prediction_moves_from_the_decode_towards_the_example_by_one_gain(tiny):
    dataset, result, _ = tiny
    trained, scene = result.model, dataset.scene("abstract_1")
    examples = participant_examples(dataset, result.split.test[0], ["abstract_1"])
    placed = {p.object: (p.x, p.y) for p in examples[0].placements if p.placed}
    mine = np.array([o in placed for o in scene.object_ids])  # the held-out box is not in the example
    assert mine.sum() >= 3 and not mine.all()
    seen = np.array([placed[o] for o in scene.object_ids if o in placed])

    decoded = predicted_xy(trained, examples, scene, example_shrinkage=False)
    assert np.abs(decoded[mine] - seen).max() > 0.01  # 20 epochs: the decode is not the example
    assert np.allclose(predicted_xy(trained, examples, scene, example_noise={"abstract_1": 1e6}), decoded)
    exact = predicted_xy(trained, examples, scene, example_noise={"abstract_1": 1e-12})
    assert np.allclose(exact[mine], seen, atol=1e-6) and np.allclose(exact[~mine], decoded[~mine])
    assert np.allclose(predicted_xy(trained, examples, scene, example_noise={"dining": 1e-12}), decoded)  # not this scene's

    noise = trained.config.example_noise["abstract_1"] / 5  # a less noisy population: part of the way
    blended = predicted_xy(trained, examples, scene, example_noise={"abstract_1": noise})
    step, towards = blended[mine] - decoded[mine], seen - decoded[mine]
    gain = (step * towards).sum() / (towards**2).sum()
    assert 0.05 < gain < 0.95
    assert np.allclose(step, gain * towards, atol=1e-6)  # one gain for every object of the example
    assert np.allclose(blended[~mine], decoded[~mine])  # an object the example lacks keeps the decode
