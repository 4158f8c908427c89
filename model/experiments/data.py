"""From the dataset format to the Method interface's value types, and the ground truth of a
simulated study (when there is one)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any

from model.methods.base import Pose, TrainingData, UserExamples
from sim_scenes.dataset import Dataset, Participant
from sim_scenes.schema import Scene


def held_out_ids(scene: Scene) -> set[str]:
    return {o.id for o in scene.objects if o.held_out}


def user_examples(participant: Participant, scenes: dict[str, Scene], drop_held_out: bool = True) -> UserExamples:
    """A participant's submitted arrangements (placed objects only). Held-out objects are left out
    unless asked for: only the unseen-object experiment looks at them, as its answer."""
    arrangements: dict[str, dict[str, Pose]] = {}
    for arrangement in participant.arrangements:
        if arrangement.state != "submitted" or arrangement.scene not in scenes:
            continue
        skip = held_out_ids(scenes[arrangement.scene]) if drop_held_out else set()
        poses = {p.object: Pose(p.x, p.y, p.yaw) for p in arrangement.placements if p.placed and p.object not in skip}
        if poses:
            arrangements[arrangement.scene] = poses
    return UserExamples(participant.id, arrangements)


@dataclass
class StudyData:
    """A dataset split into training and test users, in the Method interface's terms."""

    dataset: Dataset
    train_ids: list[str]
    test_ids: list[str]
    scenes: dict[str, Scene] = field(init=False)
    users: dict[str, UserExamples] = field(init=False)
    users_with_held_out: dict[str, UserExamples] = field(init=False)

    def __post_init__(self) -> None:
        self.scenes = {s.id: s for s in self.dataset.scenes}
        self.users = {p.id: user_examples(p, self.scenes) for p in self.dataset.participants}
        self.users_with_held_out = {p.id: user_examples(p, self.scenes, False) for p in self.dataset.participants}

    def training(self, scene_ids: Iterable[str]) -> TrainingData:
        """The training users' arrangements of these scenes, held-out objects removed."""
        wanted = list(scene_ids)
        users = [self.users[u].only(wanted) for u in self.train_ids]
        users = [u for u in users if u.arrangements]
        return TrainingData({s: self.scenes[s] for s in wanted}, users, self.dataset)

    def test_users(self, scene_ids: Iterable[str], with_held_out: bool = False) -> list[UserExamples]:
        """Test users who submitted every one of these scenes."""
        wanted = list(scene_ids)
        table = self.users_with_held_out if with_held_out else self.users
        return [table[u] for u in self.test_ids if all(s in table[u].arrangements for s in wanted)]


class GroundTruth:
    """A simulated study's truth sidecar (`sim_scenes.simulated.Truth`): each simulated
    participant's noise-free ideal arrangement and their latent preferences."""

    def __init__(self, truth: Any) -> None:
        self.truth = truth
        self._external = truth.by_participant_id()

    @classmethod
    def load(cls, path: str | Path) -> GroundTruth:
        from sim_scenes.simulated import load_truth

        return cls(load_truth(path))

    def profile(self, user_id: str) -> Any | None:
        external = self._external.get(user_id, user_id)
        return self.truth.profiles.get(external)

    def ideal(self, user_id: str, scene: Scene) -> dict[str, Pose] | None:
        from sim_scenes.simulated import ideal_arrangement

        external = self._external.get(user_id, user_id)
        if external not in self.truth.profiles:
            return None
        placements = self.truth.ideals.get(external, {}).get(scene.id)
        if placements is None:
            placements = ideal_arrangement(self.truth.profiles[external], scene)
        return {p.object: Pose(p.x, p.y, p.yaw) for p in placements if p.placed}

    def label(self, user_id: str, scene: Scene) -> str | None:
        """The preferences that shape this scene most (the paper's user-space figure): grouping and
        line direction in abstract scenes (each moves every object), handedness in real ones."""
        profile = self.profile(user_id)
        if profile is None:
            return None
        if scene.kind == "abstract":
            return f"by {profile.grouping}, lines along {profile.line_axis}"
        return f"{profile.handedness}-handed"

    @staticmethod
    def rating(error_cm: float) -> float:
        from sim_scenes.simulated import proxy_rating

        return float(proxy_rating(error_cm))


def default_truth_path(data_path: Path) -> Path:
    """Where `tidysim simulate` puts the truth sidecar next to a dataset file."""
    return data_path.with_name(data_path.stem + ".truth.json")
