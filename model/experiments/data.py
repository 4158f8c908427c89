"""From the dataset format to the Method interface's value types, and the study's ground truth
(when its generator wrote a sidecar)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.methods.base import Pose, TrainingData, UserExamples
from sim_scenes.dataset import Dataset, Participant
from sim_scenes.schema import Scene
from sim_scenes.simulated import proxy_rating
from sim_scenes.truth import ParticipantTruth, StudyTruth, load_study_truth


def held_out_ids(scene: Scene) -> set[str]:
    return {o.id for o in scene.objects if o.held_out}


def examples_of(participant: Participant, scenes: dict[str, Scene], drop_held_out: bool = True) -> UserExamples:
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
        self.users = {p.id: examples_of(p, self.scenes) for p in self.dataset.participants}
        self.users_with_held_out = {p.id: examples_of(p, self.scenes, False) for p in self.dataset.participants}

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
    """A study's ground-truth sidecar (`sim_scenes.truth`), looked up by the dataset's participant
    ids: each participant's ideal arrangement per scene and their categorical labels."""

    def __init__(self, sidecar: StudyTruth, dataset: Dataset | None = None) -> None:
        self.sidecar = sidecar
        self._external = {p.id: p.external_id for p in dataset.participants} if dataset is not None else {}

    @classmethod
    def load(cls, path: str | Path, dataset: Dataset | None = None) -> GroundTruth:
        return cls(load_study_truth(path), dataset)

    def _person(self, user_id: str) -> ParticipantTruth | None:
        return self.sidecar.find(user_id, self._external.get(user_id))

    def labels(self, user_id: str) -> dict[str, Any]:
        person = self._person(user_id)
        return dict(person.labels) if person is not None else {}

    def ideal(self, user_id: str, scene: Scene) -> dict[str, Pose] | None:
        person = self._person(user_id)
        placements = person.ideal.get(scene.id) if person is not None else None
        if placements is None:
            return None
        return {p.object: Pose(p.x, p.y, p.yaw) for p in placements if p.placed}

    def label(self, user_id: str, scene: Scene) -> str | None:
        """The labels that shape this scene most (the sidecar's scene_labels), as one legend entry."""
        labels = self.labels(user_id)
        shown = [f"{name} {labels[name]}" for name in self.sidecar.key_labels(scene.id) if name in labels]
        return ", ".join(shown) or None

    @staticmethod
    def rating(error_cm: float) -> float:
        return float(proxy_rating(error_cm))


def mark_held_out(dataset: Dataset, objects: dict[str, list[str]]) -> Dataset:
    """The dataset with these objects also marked `held_out` (`evaluate --unseen`): dropped from all
    training data and examples, placed only as the unseen-object experiment's answer."""
    if not objects:
        return dataset
    scenes = []
    for scene in dataset.scenes:
        extra = set(objects.get(scene.id, ()))
        data = scene.model_dump()
        for obj in data["objects"]:
            obj["held_out"] = obj["held_out"] or obj["id"] in extra
        scenes.append(Scene.model_validate(data) if extra else scene)
    return Dataset.model_validate({**dataset.model_dump(), "scenes": [s.model_dump() for s in scenes]})
