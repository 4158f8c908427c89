"""One interface for NeatNet and every baseline of the paper, and a registry to find them by name.

The contract (used by `tidysim evaluate`, the CLI and the prediction service alike):

- A method is **fitted** once on the training users (`fit(TrainingData)`), then asked, per test user,
  to **predict** a pose for some objects (`predict(UserExamples, Target) -> {object_id: Pose}`).
- `UserExamples` are the arrangements the user has submitted (scene id -> object id -> Pose),
  possibly with objects masked out (the object to place is never in them for the new-object tasks).
- `Target` names the scene and the objects to place. The scene gives names, features, sizes and the
  surface; for an arbitrary list of objects build one with `target_from_names`.
- Inline scenes (a robot's observed tables, in no catalogue) travel with the examples in
  `UserExamples.scenes`; a target's observed objects are the user's arrangement of the target scene.
- Settings a request may change (`Method.options`, e.g. k of the kNN methods): `with_options(k=1)`
  is a copy answering with them.
- A method that cannot answer a task (e.g. Positive-Example for an object the user never placed)
  raises `NotApplicable`; tables show '---' for it, as the paper does.
- `state_dict()` returns plain data only (dicts, lists, str, int, float, bool, None, torch tensors),
  so `save_method` / `load_method` round-trip a fitted method through
  `torch.save` / `torch.load(weights_only=True)`: no pickled classes, safe to load.

Coordinates and units are those of `sim_scenes.schema` (metres, yaw radians about +z).

Register a method with `@register("Mean-Position")`; `get_method(name, **kwargs)` builds one,
`available_methods()` lists the names (style of lerobot's policy registry).
"""

from __future__ import annotations

import copy
import hashlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

from model.data import Pose, Target
from sim_scenes.dataset import Dataset
from sim_scenes.schema import Mesh, Scene, SceneObject, Surface, slugify


class NotApplicable(Exception):
    """The method has no answer for this task (the paper's '---' cells)."""


ObjectPoses = dict[str, Pose]  # object id -> pose (one arrangement of a scene)


@dataclass
class UserExamples:
    """The submitted arrangements of one user: scene id -> object id -> pose (placed objects only).
    `scenes`: definitions of example scenes that are in no catalogue (e.g. a robot's observed table,
    sent inline to /predict); methods that need only names and positions use them."""

    user_id: str
    arrangements: dict[str, ObjectPoses] = field(default_factory=dict)
    scenes: dict[str, Scene] = field(default_factory=dict)

    def without(self, scene_id: str, object_ids: Iterable[str] = ()) -> UserExamples:
        """A copy with `object_ids` masked out of `scene_id` (all of the scene if none given)."""
        masked = set(object_ids)
        arrangements = {}
        for sid, arrangement in self.arrangements.items():
            if sid != scene_id:
                arrangements[sid] = dict(arrangement)
            elif masked:
                arrangements[sid] = {o: p for o, p in arrangement.items() if o not in masked}
        return UserExamples(self.user_id, arrangements, self.scenes)

    def only(self, scene_ids: Iterable[str]) -> UserExamples:
        keep = set(scene_ids)
        return UserExamples(self.user_id, {s: dict(a) for s, a in self.arrangements.items() if s in keep}, self.scenes)


def target_from_names(
    names: list[str],
    sizes: list[tuple[float, float, float]] | None = None,
    surface: Surface | None = None,
    scene_id: str = "custom",
    kind: str = "real",
) -> Target:
    """A Target for an arbitrary list of real objects (object ids are slugs of the names)."""
    surface = surface or Surface(width=1.2, depth=0.8)
    sizes = sizes or [(0.1, 0.1, 0.1)] * len(names)
    ids = [slugify(n) or f"object_{i}" for i, n in enumerate(names)]
    if len(set(ids)) != len(ids):
        raise ValueError(f"names must be distinct after slugifying: {ids}")
    objects = [SceneObject(id=i, name=n, label=n, mesh=Mesh(builder="box"), size=s) for i, n, s in zip(ids, names, sizes)]
    scene = Scene(id=scene_id, title=scene_id, kind=kind, instructions="", surface=surface, objects=objects)
    return Target(scene, ids)


@dataclass
class TrainingData:
    """The training users' submitted arrangements plus the scene catalogue.

    `dataset` is the same data in the dataset format (what NeatNet's trainer reads); the other
    methods use `users`.
    """

    scenes: dict[str, Scene]
    users: list[UserExamples]
    dataset: Dataset | None = None

    def positions(self, scene_id: str, object_id: str) -> np.ndarray:
        """(n_users_who_placed_it, 3) array of x, y, yaw."""
        rows = [(p.x, p.y, p.yaw) for u in self.users if (p := u.arrangements.get(scene_id, {}).get(object_id)) is not None]
        return np.asarray(rows, dtype=float).reshape(-1, 3)

    def users_with(self, scene_id: str) -> list[UserExamples]:
        return [u for u in self.users if u.arrangements.get(scene_id)]


class Method(ABC):
    """Fit on training users; predict poses for a target from one user's examples."""

    name: ClassVar[str] = ""
    options: ClassVar[frozenset[str]] = frozenset()  # settable per request (`with_options`), e.g. k

    def with_options(self, **options: Any) -> Method:
        """A copy answering with other `options` (same fitted state, shared not copied)."""
        unknown = sorted(set(options) - self.options)
        if unknown:
            raise ValueError(
                f"{self.name} has no option {', '.join(unknown)}"
                + (f" (it has: {', '.join(sorted(self.options))})" if self.options else "")
            )
        method = copy.copy(self)
        vars(method).update(options)
        return method

    def fit(self, train: TrainingData) -> None:  # noqa: B027 - several baselines need no fitting
        """Learn from the training users (default: nothing to learn)."""

    @abstractmethod
    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        """A pose for every object of `target.object_ids`, or raise NotApplicable."""

    def predict_many(self, requests: list[tuple[UserExamples, Target]]) -> list[dict[str, Pose]]:
        """Several users at once (NeatNet batches them); NotApplicable if any request is."""
        return [self.predict(examples, target) for examples, target in requests]

    def config(self) -> dict[str, Any]:
        """Constructor keyword arguments (plain data), stored next to the state."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 - the default: no state to load
        pass


M = TypeVar("M", bound=type[Method])
REGISTRY: dict[str, type[Method]] = {}


def register(name: str) -> Callable[[M], M]:
    def decorate(cls: M) -> M:
        if name in REGISTRY and REGISTRY[name] is not cls:
            raise ValueError(f"method {name!r} registered twice")
        cls.name = name
        REGISTRY[name] = cls
        return cls

    return decorate


def _ensure_builtin_methods() -> None:
    # Importing the modules runs their @register decorators.
    from model.methods import baselines, neatnet_methods, pose_graph  # noqa: F401, PLC0415 they import this module


def available_methods() -> list[str]:
    _ensure_builtin_methods()
    return sorted(REGISTRY)


def get_method(name: str, **kwargs: Any) -> Method:
    _ensure_builtin_methods()
    try:
        cls = REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown method {name!r}; available: {', '.join(sorted(REGISTRY))}") from None
    return cls(**kwargs)


def save_method(method: Method, path: str | Path) -> None:
    import torch  # noqa: PLC0415 torch only where a network runs

    torch.save({"method": method.name, "config": method.config(), "state": method.state_dict()}, Path(path))


def load_method(path: str | Path) -> Method:
    import torch  # noqa: PLC0415 torch only where a network runs

    blob = torch.load(Path(path), weights_only=True)
    method = get_method(blob["method"], **blob["config"])
    method.load_state_dict(blob["state"])
    return method


# ---- small shared helpers -------------------------------------------------------------------------


def circular_mean(angles: np.ndarray) -> float:
    if len(angles) == 0:
        return 0.0
    return float(math.atan2(np.sin(angles).mean(), np.cos(angles).mean()))


def seeded_rng(seed: int, *keys: str) -> np.random.Generator:
    """A generator that depends on the seed and on the keys (e.g. user and object), so that a
    random baseline gives the same answer for the same question whatever the evaluation order."""
    material = [seed] + [int(hashlib.sha256(k.encode()).hexdigest()[:15], 16) for k in keys]
    return np.random.default_rng(material)
