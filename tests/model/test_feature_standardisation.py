"""`normalise_features`: abstract objects' features standardised over the training objects, the
statistics kept in the config (so in the checkpoint) and applied to any object, seen or not."""

from __future__ import annotations

import numpy as np
import torch

from model.checkpoint import TrainedNeatNet
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.schema import semantic_features
from sim_scenes.simulated import simulate_dataset


def test_features_are_standardised_with_statistics_kept_in_the_checkpoint(tmp_path):
    dataset = simulate_dataset("features", ["abstract_1"], 8, seed=1)[0]
    config = NeatNetConfig.preset("abstract", epochs=2, normalise_features=True)
    result = train(dataset, TrainConfig(config, n_test=1, out_dir=tmp_path))
    trained = result.model.config
    scene = dataset.scene("abstract_1")
    raw = np.array([semantic_features(o) for o in scene.objects if not o.held_out])
    np.testing.assert_allclose(trained.feature_shift, raw.mean(axis=0), atol=1e-6)  # the trained objects, not the held-out box
    std = raw.std(axis=0, ddof=0)
    np.testing.assert_allclose(trained.feature_scale, np.where(std > 1e-6, std, 1.0), rtol=1e-5)
    # the first layer sees standardised features: zero mean, unit spread where a feature varies
    extractor = result.model.model.semantic
    features = torch.tensor(raw, dtype=torch.float32)
    standard = (features - extractor.feature_shift) / extractor.feature_scale
    torch.testing.assert_close(standard.mean(dim=0), torch.zeros(raw.shape[1]), atol=1e-5, rtol=0)
    assert float(standard[:, 0].std(unbiased=False)) > 0.99  # size_x, 5-15 cm raw
    again = TrainedNeatNet.from_checkpoint(result.checkpoint)
    assert again.config.feature_shift == trained.feature_shift
    torch.testing.assert_close(again.model.semantic.feature_scale, extractor.feature_scale)


def test_without_it_the_features_are_raw():
    dataset = simulate_dataset("features", ["abstract_1"], 6, seed=1)[0]
    result = train(dataset, TrainConfig(NeatNetConfig.preset("abstract", epochs=1, normalise_features=False), n_test=1))
    assert result.model.config.feature_shift is None
    assert torch.all(result.model.model.semantic.feature_scale == 1) and torch.all(result.model.model.semantic.feature_shift == 0)
