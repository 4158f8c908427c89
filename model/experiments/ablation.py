"""NeatNet known-scene ablations on one scene: error vs the simulated ideal of the test users
(and of the training users, to tell underfitting from a generalisation gap) next to
Positive-Example (the user's own example) on the same users.

    python -m model.experiments.ablation results/sim75/data/sim75.json abstract_1 --seed 0 \
        --epochs 500 --set beta=0.01 --set normalise_features=true

Prints one JSON line per run (the change, errors in cm, final loss, seconds).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from model.data import Target
from model.evaluation import participant_examples
from model.experiments.data import GroundTruth
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.dataset import Dataset, load as load_dataset


def ideal_errors_cm(trained: Any, dataset: Dataset, truth: GroundTruth, scene_id: str, users: list[str]) -> tuple[float, float]:
    """(NeatNet, Positive-Example) mean error vs ideal in cm over these users' objects of one scene."""
    scene = dataset.scene(scene_id)
    queries, ideals, owns = [], [], []
    for pid in users:
        examples = participant_examples(dataset, pid, [scene_id])
        ideal = truth.ideal(pid, scene)
        if not examples or ideal is None:
            continue
        objects = [p.object for p in examples[0].placements]
        queries.append((examples, [Target(scene, objects)]))
        ideals.append(ideal)
        owns.append({p.object: (p.x, p.y) for p in examples[0].placements})
    neat, positive = [], []
    for (_, [target]), [poses], ideal, own in zip(queries, trained.predict_batch(queries), ideals, owns):
        for o in target.object_ids:
            neat.append(math.hypot(poses[o].x - ideal[o].x, poses[o].y - ideal[o].y))
            positive.append(math.hypot(own[o][0] - ideal[o].x, own[o][1] - ideal[o].y))
    # per-user means averaged = per-object mean here (every user places the same objects)
    return 100 * float(np.mean(neat)), 100 * float(np.mean(positive))


def run(dataset: Dataset, truth: GroundTruth, scene_id: str, seed: int, overrides: dict[str, Any]) -> dict[str, Any]:
    config = NeatNetConfig.preset(dataset.scene(scene_id).kind, **overrides)
    result = train(dataset, TrainConfig(neatnet=config, scenes=[scene_id], seed=seed))
    test, positive_test = ideal_errors_cm(result.model, dataset, truth, scene_id, result.split.test)
    fit, positive_train = ideal_errors_cm(result.model, dataset, truth, scene_id, result.split.train)
    return {
        "scene": scene_id,
        "seed": seed,
        "set": overrides,
        "neatnet_test_cm": round(test, 2),
        "positive_example_test_cm": round(positive_test, 2),
        "neatnet_train_cm": round(fit, 2),
        "positive_example_train_cm": round(positive_train, 2),
        "final_loss": round(result.history[-1]["loss"], 5),
        "seconds": round(result.seconds, 1),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("scenes", help="scene ids, comma separated")
    parser.add_argument("--truth", type=Path, help="ground-truth sidecar (default: <data>.truth.json beside it)")
    parser.add_argument("--seed", type=int, nargs="+", default=[0])
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=JSON", help="NeatNetConfig override")
    args = parser.parse_args(argv)
    dataset = load_dataset(args.data)
    truth = GroundTruth.load(args.truth or args.data.with_suffix(".truth.json"), dataset)
    overrides = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    for scene_id in args.scenes.split(","):
        for seed in args.seed:
            print(json.dumps(run(dataset, truth, scene_id, seed, overrides)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
