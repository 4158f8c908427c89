"""How well a trained NeatNet reconstructs participants' scenes (the known-scene task), next to
the Mean-Position baseline on the same objects.

    summary = heldout_summary(trained, dataset)  # {"test_users", "neatnet_cm", "no_prefs_cm", "mean_position_cm"}
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from model.checkpoint import TrainedNeatNet
from model.data import Example, Target, arrangement_counts
from model.experiments.data import StudyData
from model.methods.base import UserExamples
from model.methods.baselines import MeanPosition
from sim_scenes.dataset import Dataset


def participant_examples(
    dataset: Dataset, participant_id: str, scene_ids: Sequence[str], *, drop_held_out: bool = True
) -> list[Example]:
    """A participant's submitted arrangements of `scene_ids` as inference Examples (placed
    objects only; held-out objects dropped, as in the training data)."""
    p = next(p for p in dataset.participants if p.id == participant_id)
    out = []
    for a in p.arrangements:
        if a.state == "submitted" and a.scene in scene_ids:
            scene = dataset.scene(a.scene)
            held = {o.id for o in scene.objects if o.held_out} if drop_held_out else set()
            out.append(Example(scene, [pl for pl in a.placements if pl.placed and pl.object not in held]))
    return out


def position_errors(
    trained: TrainedNeatNet,
    dataset: Dataset,
    participant_ids: Sequence[str],
    *,
    zero_u: bool = False,
    scene_ids: Sequence[str] | None = None,
) -> np.ndarray:
    """Per-object position errors (metres): each participant's scenes (`scene_ids`, default the
    trained scenes; placed, not held-out objects) reconstructed from all of them - the known-scene task."""
    scene_ids = trained.meta["scenes"] if scene_ids is None else scene_ids
    queries = []
    for pid in participant_ids:
        examples = participant_examples(dataset, pid, scene_ids)
        if examples:
            queries.append((examples, [Target(ex.scene, [p.object for p in ex.placements]) for ex in examples]))
    errors: list[float] = []
    for (examples, _), predicted in zip(queries, trained.predict_batch(queries, zero_u=zero_u)):
        for ex, poses in zip(examples, predicted):
            errors += [math.hypot(poses[p.object].x - p.x, poses[p.object].y - p.y) for p in ex.placements]
    return np.asarray(errors)


def mean_position_errors(
    dataset: Dataset, train_ids: Sequence[str], participant_ids: Sequence[str], scene_ids: Sequence[str]
) -> np.ndarray:
    """The Mean-Position baseline's per-object errors (metres) on the same objects as
    `position_errors`, fitted on `train_ids`."""

    method = MeanPosition()
    method.fit(StudyData(dataset, list(train_ids), list(participant_ids)).training(scene_ids))
    errors = []
    for pid in participant_ids:
        for ex in participant_examples(dataset, pid, scene_ids):
            predicted = method.predict(UserExamples(pid), Target(ex.scene, [p.object for p in ex.placements]))
            errors += [math.hypot(predicted[p.object].x - p.x, predicted[p.object].y - p.y) for p in ex.placements]
    return np.asarray(errors)


def heldout_summary(trained: TrainedNeatNet, dataset: Dataset) -> dict[str, float | None]:
    """Known-scene error (cm) on the model's test users: NeatNet, NeatNet-No-Prefs (u = 0) and
    Mean-Position, each the mean over all their objects of the scenes training participants
    arranged (None where each participant has a scene of their own)."""
    split = trained.recorded_split()
    counts = arrangement_counts(dataset, split.train, trained.meta["scenes"])
    scene_ids = [s for s, n in counts.items() if n]

    def cm(errors: np.ndarray) -> float | None:
        return round(100 * float(errors.mean()), 2) if errors.size else None

    return {
        "test_users": len(split.test),
        "neatnet_cm": cm(position_errors(trained, dataset, split.test, scene_ids=scene_ids)),
        "no_prefs_cm": cm(position_errors(trained, dataset, split.test, zero_u=True, scene_ids=scene_ids)),
        "mean_position_cm": cm(mean_position_errors(dataset, split.train, split.test, scene_ids)),
    }
