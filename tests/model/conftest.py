"""Fixtures for model tests (shared file: append new fixtures, do not rewrite others').

`toy_dataset`: a tiny hand-made study on the bundled dining scene (real, word vectors) and
abstract_1 (abstract, features). Right-handed users put the fork left of the plate and the
knife/spoon/cup right of it; left-handed users mirror that. In abstract_1, colour groupers put
red objects in the left line, blue in the right; shape groupers put boxes left, cylinders right.
Each user adds a small personal offset and placement noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_scenes.catalog import get_scene
from sim_scenes.dataset import Arrangement, Dataset, Participant, Placement, StudyInfo

# dining: offset from the plate for a right-handed user (x mirrored for left-handed ones)
DINING_LAYOUT = {
    "plate": (0.0, 0.0),
    "fork": (-0.17, 0.0),
    "knife": (0.17, 0.0),
    "spoon": (0.21, 0.0),
    "cup": (0.2, 0.16),
    "glass": (0.08, 0.2),
    "napkin": (-0.28, 0.0),
    "bowl": (0.0, 0.01),
    "salt": (-0.05, 0.28),
    "pepper": (0.05, 0.28),
}


def _dining(rng: np.random.Generator, hand: int, noise: float) -> Arrangement:
    base = np.array([0.0, -0.2]) + rng.normal(0, 0.02, 2)
    placements = []
    for obj, (dx, dy) in DINING_LAYOUT.items():
        x, y = base + np.array([hand * dx, dy]) + rng.normal(0, noise, 2)
        placements.append(Placement(object=obj, x=float(x), y=float(y), yaw=float(rng.normal(0, 0.05))))
    return Arrangement(scene="dining", placements=placements)


def _abstract(rng: np.random.Generator, by_colour: bool, noise: float) -> Arrangement:
    scene = get_scene("abstract_1")
    placements = []
    rank: dict[str, int] = {}
    for obj in scene.objects:
        if obj.held_out:
            continue
        left = (obj.colour.lower() == "#d03a2f") if by_colour else (obj.shape == "box")
        line = "L" if left else "R"
        rank[line] = rank.get(line, -1) + 1
        x = (-0.15 if left else 0.15) + rng.normal(0, noise)
        y = -0.15 + 0.1 * rank[line] + rng.normal(0, noise)
        placements.append(Placement(object=obj.id, x=float(x), y=float(y)))
    return Arrangement(scene="abstract_1", placements=placements)


def make_toy_dataset(n_users: int = 24, seed: int = 0, noise: float = 0.008, scenes=("dining", "abstract_1")) -> Dataset:
    rng = np.random.default_rng(seed)
    participants = []
    for i in range(n_users):
        hand = 1 if i % 2 == 0 else -1
        by_colour = (i // 2) % 2 == 0
        arrangements = []
        if "dining" in scenes:
            arrangements.append(_dining(rng, hand, noise))
        if "abstract_1" in scenes:
            arrangements.append(_abstract(rng, by_colour, noise))
        participants.append(Participant(id=f"p{i:03d}", simulated=True, arrangements=arrangements))
    return Dataset(
        study=StudyInfo(name="toy", scenes=list(scenes)),
        scenes=[get_scene(s) for s in scenes],
        participants=participants,
    )


def toy_handedness(participant_id: str) -> int:
    return 1 if int(participant_id[1:]) % 2 == 0 else -1


@pytest.fixture(scope="session")
def toy_dataset() -> Dataset:
    return make_toy_dataset()
