"""Position normalisation: a trained scene by its training positions, an unknown scene (a robot's
inline table) by its own surface, and checkpoints from before the surface ratio as they were."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.checkpoint import CHECKPOINT_NAME, TrainedNeatNet
from model.data import Normaliser
from model.methods.base import target_from_names
from model.train import TrainConfig, train
from sim_scenes.schema import Surface
from sim_scenes.simulated import simulate_dataset


def fitted() -> Normaliser:
    positions = {"dining": np.array([[0.1, 0.0], [-0.1, 0.0], [0.3, 0.2]]), "office": np.array([[0.0, 0.0], [0.8, 0.0]])}
    surfaces = {"dining": Surface(width=1.2, depth=0.8), "office": Surface(width=1.6, depth=0.8)}
    return Normaliser.fit(positions, surfaces)


def test_an_unknown_scene_is_scaled_by_its_own_surface() -> None:
    norm = fitted()
    ratios = [norm.scales["dining"] / (0.5 * math.hypot(1.2, 0.8)), norm.scales["office"] / (0.5 * math.hypot(1.6, 0.8))]
    assert norm.surface_ratio == pytest.approx(float(np.median(ratios)))
    shelf = target_from_names(["mug", "pen"], surface=Surface(width=0.6, depth=0.3), scene_id="request-target").scene
    centre, scale = norm.centre_scale(shelf)
    assert tuple(centre) == (0.0, 0.0) and scale == pytest.approx(norm.surface_ratio * 0.5 * math.hypot(0.6, 0.3))
    big = target_from_names(["mug", "pen"], surface=Surface(width=2.4, depth=1.2), scene_id="request-target").scene
    assert norm.centre_scale(big)[1] == pytest.approx(4 * scale)  # twice the size, twice the scale
    xy = np.array([[0.2, -0.1]])
    assert norm.denormalise(shelf, norm.normalise(shelf, xy)) == pytest.approx(xy)
    # a trained scene keeps its own centre and scale, by id or by Scene
    dining = target_from_names(["mug"], surface=Surface(width=3.0, depth=3.0), scene_id="dining").scene
    assert norm.centre_scale(dining)[1] == norm.centre_scale("dining")[1] == norm.scales["dining"]
    # an id alone tells no surface: the largest trained scale, as before
    assert norm.centre_scale("request-target")[1] == max(norm.scales.values())


def test_the_ratio_round_trips_and_old_checkpoints_keep_the_largest_scale() -> None:
    norm = fitted()
    again = Normaliser.from_dict(norm.to_dict())
    assert again == norm and again.surface_ratio is not None
    old = {"centres": {k: list(v) for k, v in norm.centres.items()}, "scales": dict(norm.scales)}  # a checkpoint before the ratio
    legacy = Normaliser.from_dict(old)
    shelf = target_from_names(["mug"], surface=Surface(width=0.6, depth=0.3), scene_id="request-target").scene
    assert legacy.surface_ratio is None and legacy.centre_scale(shelf)[1] == max(norm.scales.values())
    assert Normaliser.fit({"dining": np.array([[0.0, 0.0], [0.1, 0.0]])}).surface_ratio is None  # no surfaces given


def test_training_stores_the_surface_ratio(tmp_path) -> None:
    dataset, _ = simulate_dataset("ratio", ["abstract_1"], 4, seed=0)
    train(dataset, TrainConfig(epochs=1, n_test=1, out_dir=tmp_path))
    payload = TrainedNeatNet.read_checkpoint(tmp_path / CHECKPOINT_NAME)
    surface = dataset.scene("abstract_1").surface
    expected = payload["normaliser"]["scales"]["abstract_1"] / (0.5 * math.hypot(surface.width, surface.depth))
    assert payload["normaliser"]["surface_ratio"] == pytest.approx(expected)
