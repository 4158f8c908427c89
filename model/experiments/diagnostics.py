"""Diagnostics for docs/results.md: what a simulated study lets a method achieve at best.

`peer_oracle` answers "how good is knowing the person's discrete preferences?": for each test user
and scene it takes the mean arrangement of the training users who share their discrete factors
(handedness for real scenes; grouping, group flip, line axis and size order for abstract ones;
optionally also spacing) and scores it against the test user's noise-free ideal. What is left is
the part of the person's ideal that only continuous factors (offset, gap) explain, which a method
must read off the person's own example.

    .venv/bin/python -m model.experiments.diagnostics results/sim75/data/sim75.json 0 1 2
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from model.experiments.data import GroundTruth, StudyData
from model.experiments.run import split_study
from sim_scenes.dataset import load
from sim_scenes.schema import Scene
from sim_scenes.truth import default_sidecar_path

# the simulator's discrete labels that decide an arrangement (docs/simulated-participants.md)
DISCRETE = {"abstract": ("grouping", "group_flip", "line_axis", "size_order"), "real": ("handedness",)}


def discrete_factors(scene: Scene, with_spacing: bool = False) -> Callable[[dict[str, Any]], tuple]:
    names = DISCRETE[scene.kind] + (("spacing",) if with_spacing else ())

    def key(labels: dict[str, Any]) -> tuple:
        return tuple(labels.get(n) for n in names)

    return key


def peer_oracle(
    study: StudyData, truth: GroundTruth, scene_id: str, with_spacing: bool = False, own_centre: bool = False
) -> float:
    """Mean over test users of the error (cm) vs their ideal of their discrete-preference peers'
    mean arrangement (NaN if a test user has no peer in training). `own_centre`: that arrangement
    moved so its centre is the centre of the user's own example (what the offset alone explains)."""
    scene = study.scenes[scene_id]
    key = discrete_factors(scene, with_spacing)
    errors = []
    for test_id in study.test_ids:
        own = study.users[test_id].arrangements.get(scene_id)
        if not own:
            continue
        ideal, labels = truth.ideal(test_id, scene), truth.labels(test_id)
        found = [study.users[u].arrangements.get(scene_id) for u in study.train_ids if key(truth.labels(u)) == key(labels)]
        peers = [p for p in found if p]
        if not peers or ideal is None:
            errors.append(np.nan)
            continue
        objects = [o for o in own if any(o in p for p in peers)]
        mean = np.array([np.mean([[p[o].x, p[o].y] for p in peers if o in p], axis=0) for o in objects])
        if own_centre:
            mean += np.mean([[own[o].x, own[o].y] for o in objects], axis=0) - mean.mean(axis=0)
        target = np.array([[ideal[o].x, ideal[o].y] for o in objects])
        errors.append(float(100.0 * np.linalg.norm(mean - target, axis=1).mean()))
    return float(np.nanmean(errors)) if errors else float("nan")


def main(argv: list[str]) -> int:
    data = Path(argv[0])
    seeds = [int(s) for s in argv[1:]] or [0]
    dataset = load(data)
    truth = GroundTruth.load(default_sidecar_path(data), dataset)
    scenes = list(dataset.study.scenes)
    print("| seed | " + " | ".join(f"{s}: discrete / + spacing / + own centre" for s in scenes) + " |")
    print("|---|" + "---|" * len(scenes))
    for seed in seeds:
        study = split_study(dataset, 8, seed)
        cells = [
            f"{peer_oracle(study, truth, s):.2f} / {peer_oracle(study, truth, s, True):.2f}"
            f" / {peer_oracle(study, truth, s, own_centre=True):.2f}"
            for s in scenes
        ]
        print(f"| {seed} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
