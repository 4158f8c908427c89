"""The paper's baselines (section 4.3), each behind the Method interface.

Not personalised: Random-Position, Mean-Position, Random-User (and Pose-Graph, in pose_graph.py).
Personalised by copying or by similarity: Positive-Example, Mean-With-Offset, Nearest-Neighbour,
Weighted-kNN-Regression, kNN-Scene-Projection. Random methods draw from a generator seeded by
(seed, user, scene, object), so answers do not depend on evaluation order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from model.methods.base import (
    Method,
    NotApplicable,
    Pose,
    Target,
    TrainingData,
    UserExamples,
    circular_mean,
    register,
    seeded_rng,
)
from model.methods.features import ObjectDescriptors, WordVectors, pairwise_distances
from sim_scenes.schema import Scene


def _user_scene(examples: UserExamples, target: Target) -> dict[str, Pose]:
    """The user's placed objects of the target scene, minus the objects to place."""
    placed = examples.arrangements.get(target.scene.id, {})
    asked = set(target.object_ids)
    return {o: p for o, p in placed.items() if o not in asked}


@register("Positive-Example")
class PositiveExample(Method):
    """Copy the user's own example of the scene (unavailable for objects they did not place)."""

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        placed = examples.arrangements.get(target.scene.id, {})
        missing = [o for o in target.object_ids if o not in placed]
        if missing:
            raise NotApplicable(f"user {examples.user_id} has no example position for {missing}")
        return {o: placed[o] for o in target.object_ids}


@register("Random-Position")
class RandomPosition(Method):
    """Uniformly random position on the surface (footprint kept on it) and random yaw."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed

    def config(self) -> dict[str, Any]:
        return {"seed": self.seed}

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        surface = target.scene.surface
        poses = {}
        for obj in target.objects():
            rng = seeded_rng(self.seed, examples.user_id, target.scene.id, obj.id)
            half_w = max(surface.width / 2 - obj.footprint_radius, 0.0)
            half_d = max(surface.depth / 2 - obj.footprint_radius, 0.0)
            x, y = rng.uniform(-half_w, half_w), rng.uniform(-half_d, half_d)
            poses[obj.id] = Pose(float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        return poses


@register("Mean-Position")
class MeanPosition(Method):
    """Each object's mean pose over the training users' arrangements of the scene."""

    def __init__(self) -> None:
        self.means: dict[str, dict[str, list[float]]] = {}

    def fit(self, train: TrainingData) -> None:
        self.means = {}
        for scene_id, scene in train.scenes.items():
            for object_id in scene.object_ids:
                rows = train.positions(scene_id, object_id)
                if len(rows):
                    mean = [float(rows[:, 0].mean()), float(rows[:, 1].mean()), circular_mean(rows[:, 2])]
                    self.means.setdefault(scene_id, {})[object_id] = mean

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        known = self.means.get(target.scene.id, {})
        missing = [o for o in target.object_ids if o not in known]
        if missing:
            raise NotApplicable(f"no training positions for {missing} in scene {target.scene.id!r}")
        return {o: Pose(*known[o]) for o in target.object_ids}

    def state_dict(self) -> dict[str, Any]:
        return {"means": self.means}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.means = state["means"]


@register("Mean-With-Offset")
class MeanWithOffset(Method):
    """The mean position of the user's other objects in the scene plus a random offset of one
    footprint radius of the new object (the paper: 'to minimise collisions')."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed

    def config(self) -> dict[str, Any]:
        return {"seed": self.seed}

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        others = _user_scene(examples, target)
        if not others:
            raise NotApplicable("the user placed no other object of this scene")
        centre = np.array([[p.x, p.y] for p in others.values()]).mean(axis=0)
        poses = {}
        for obj in target.objects():
            rng = seeded_rng(self.seed, examples.user_id, target.scene.id, obj.id)
            angle = rng.uniform(-math.pi, math.pi)
            offset = obj.footprint_radius * np.array([math.cos(angle), math.sin(angle)])
            x, y = centre + offset
            poses[obj.id] = Pose(float(x), float(y), 0.0)
        return poses


class _SimilarityMethod(Method):
    """Shared by the methods that look up the user's placements of the most similar objects."""

    def __init__(self, word_vectors: WordVectors | None = None) -> None:
        self.descriptors = ObjectDescriptors(word_vectors)

    def _distances(self, target: Target, reference_scene: Scene, reference_ids: list[str]) -> np.ndarray:
        asked = self.descriptors(target.scene, target.object_ids)
        refs = self.descriptors(reference_scene, reference_ids)
        return pairwise_distances(asked, refs)


def checked_k(k: object) -> int:
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k must be a whole number of at least 1, not {k!r}")
    return k


def _weighted_pose(poses: list[Pose], distances: np.ndarray) -> Pose:
    """Inverse-distance weighted mean; an exact match (distance 0) dominates."""
    weights = 1.0 / (distances + 1e-6)
    weights = weights / weights.sum()
    xy = np.array([[p.x, p.y] for p in poses])
    yaw = np.array([p.yaw for p in poses])
    x, y = weights @ xy
    yaw_mean = math.atan2(weights @ np.sin(yaw), weights @ np.cos(yaw))
    return Pose(float(x), float(y), float(yaw_mean))


@register("Nearest-Neighbour")
class NearestNeighbour(_SimilarityMethod):
    """Place the object next to the user's placed object with the closest word embedding
    (features for abstract objects): beside it along x, on the side towards the surface centre,
    so the footprints touch; same yaw as the neighbour."""

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        others = _user_scene(examples, target)
        if not others:
            raise NotApplicable("the user placed no other object of this scene")
        reference_ids = list(others)
        nearest = self._distances(target, target.scene, reference_ids).argmin(axis=1)
        poses = {}
        for obj, index in zip(target.objects(), nearest):
            neighbour = target.scene.object(reference_ids[index])
            anchor = others[neighbour.id]
            gap = neighbour.size[0] / 2 + obj.size[0] / 2
            side = -1.0 if anchor.x > 0 else 1.0
            poses[obj.id] = Pose(anchor.x + side * gap, anchor.y, anchor.yaw)
        return poses


@register("Weighted-kNN-Regression")
class WeightedKnnRegression(_SimilarityMethod):
    """Inverse-word-distance weighted mean position of the user's k most similar placed objects."""

    options = frozenset({"k"})

    def __init__(self, k: int = 3, word_vectors: WordVectors | None = None) -> None:
        super().__init__(word_vectors)
        self.k = checked_k(k)

    def config(self) -> dict[str, Any]:
        return {"k": self.k}

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        others = _user_scene(examples, target)
        if not others:
            raise NotApplicable("the user placed no other object of this scene")
        reference_ids = list(others)
        distances = self._distances(target, target.scene, reference_ids)
        return {
            object_id: _k_nearest_pose(row, [others[r] for r in reference_ids], self.k)
            for object_id, row in zip(target.object_ids, distances)
        }


def _k_nearest_pose(distances: np.ndarray, poses: list[Pose], k: int) -> Pose:
    nearest = np.argsort(distances, kind="stable")[:k]
    return _weighted_pose([poses[i] for i in nearest], distances[nearest])


@register("Random-User")
class RandomUser(Method):
    """Copy how one random training user (who placed all the objects) arranged the scene."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.arrangements: dict[str, list[dict[str, list[float]]]] = {}

    def config(self) -> dict[str, Any]:
        return {"seed": self.seed}

    def fit(self, train: TrainingData) -> None:
        self.arrangements = {}
        for user in train.users:
            for scene_id, arrangement in user.arrangements.items():
                poses = {o: [p.x, p.y, p.yaw] for o, p in arrangement.items()}
                self.arrangements.setdefault(scene_id, []).append(poses)

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        asked = set(target.object_ids)
        candidates = [a for a in self.arrangements.get(target.scene.id, []) if asked <= a.keys()]
        if not candidates:
            raise NotApplicable(f"no training user placed all of {sorted(asked)}")
        chosen = candidates[seeded_rng(self.seed, examples.user_id, target.scene.id).integers(len(candidates))]
        return {o: Pose(*chosen[o]) for o in target.object_ids}

    def state_dict(self) -> dict[str, Any]:
        return {"arrangements": self.arrangements}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.arrangements = state["arrangements"]


@register("kNN-Scene-Projection")
class KnnSceneProjection(_SimilarityMethod):
    """Project the user's other scene(s) onto the new one: each object goes to the inverse-distance
    weighted mean position of the k most similar objects the user placed in their example scenes
    (of the same kind, so descriptors are comparable), stored or sent inline."""

    options = frozenset({"k"})

    def __init__(self, k: int = 3, word_vectors: WordVectors | None = None) -> None:
        super().__init__(word_vectors)
        self.k = checked_k(k)
        self.scenes: dict[str, Scene] = {}

    def config(self) -> dict[str, Any]:
        return {"k": self.k}

    def fit(self, train: TrainingData) -> None:
        self.scenes = dict(train.scenes)

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        scenes = {**self.scenes, **examples.scenes, target.scene.id: target.scene}
        distance_rows, reference_poses = [], []
        for scene_id, arrangement in examples.arrangements.items():
            scene = scenes.get(scene_id)
            if scene is None or scene.kind != target.scene.kind or scene_id == target.scene.id or not arrangement:
                continue
            reference_ids = list(arrangement)
            distance_rows.append(self._distances(target, scene, reference_ids))
            reference_poses += [arrangement[r] for r in reference_ids]
        if not reference_poses:
            raise NotApplicable("the user has no example scene of the same kind to project from")
        distances = np.concatenate(distance_rows, axis=1)
        return {object_id: _k_nearest_pose(row, reference_poses, self.k) for object_id, row in zip(target.object_ids, distances)}

    def state_dict(self) -> dict[str, Any]:
        return {"scenes": {sid: s.model_dump_json() for sid, s in self.scenes.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.scenes = {sid: Scene.model_validate_json(js) for sid, js in state["scenes"].items()}
