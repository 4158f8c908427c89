"""How far NeatNet's known-scene prediction should trust the user's example (example shrinkage,
docs/model.md "Abstract scenes", point 4), measured on validation users: per seed, 8 of the
split's training users are held out (never its test users), NeatNet trains on the rest, and the
held-out users' error vs the simulated ideal is printed with shrinkage off, with the trained
noise estimate scaled by each factor, and for Positive-Example.

    python -m model.experiments.shrinkage results/sim75/data/sim75.json --seed 0 1 2
"""

from __future__ import annotations

import argparse
import random
import sys
from pathlib import Path

from model.data import split_participants
from model.experiments.ablation import ideal_errors_cm
from model.experiments.data import GroundTruth
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.dataset import load as load_dataset

FACTORS = (1, 1.5, 2, 3, 5, 10)
VALIDATION_USERS = 8


def validate(dataset, truth: GroundTruth, scene_id: str, seed: int) -> str:
    split = split_participants(dataset, n_test=8, seed=seed, scenes=[scene_id])
    held = random.Random(100 + seed).sample(sorted(split.train), VALIDATION_USERS)
    fit = sorted(set(split.train) - set(held))
    config = NeatNetConfig.preset(dataset.scene(scene_id).kind)
    trained = train(dataset, TrainConfig(config, scenes=[scene_id], train_ids=fit, seed=seed)).model
    trained_config = trained.model.config
    noise = trained_config.example_noise
    if noise is None:  # training estimates it whenever the config fits u with example shrinkage (the preset does)
        raise ValueError(f"training estimated no example noise for {scene_id!r}: nothing to scale")
    sigma2 = noise[scene_id]
    trained.model.config = trained_config.replace(example_shrinkage=False)
    off, positive = ideal_errors_cm(trained, dataset, truth, scene_id, held)
    row = [f"seed {seed}", scene_id, f"noise {sigma2:.5f}", f"off {off:.2f}"]
    for factor in FACTORS:
        trained.model.config = trained_config.replace(example_noise={scene_id: factor * sigma2})
        row.append(f"x{factor} {ideal_errors_cm(trained, dataset, truth, scene_id, held)[0]:.2f}")
    return " | ".join(row + [f"Positive-Example {positive:.2f}"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--scenes", default="abstract_1,abstract_2,dining,office", help="scene ids, comma separated")
    parser.add_argument("--truth", type=Path, help="ground-truth sidecar (default: <data>.truth.json beside it)")
    parser.add_argument("--seed", type=int, nargs="+", default=[0])
    args = parser.parse_args(argv)
    dataset = load_dataset(args.data)
    truth = GroundTruth.load(args.truth or args.data.with_suffix(".truth.json"), dataset)
    for seed in args.seed:
        for scene_id in args.scenes.split(","):
            print(validate(dataset, truth, scene_id, seed), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
