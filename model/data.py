"""From a `sim_scenes.dataset.Dataset` to NeatNet's tensors.

- `split_participants`: the seeded train / test split of participants (paper: 67 / 8 of 75).
- `Normaliser`: per-scene position normalisation fitted on the training users (subtract the
  mean position, divide by the maximum distance from it), stored with the model.
- `ObjectIndex`: the distinct objects (scene id / object id) and their raw semantic input
  (word vector of the name for real scenes, `semantic_features` for abstract ones).
- `TrainingTensors`: the scenes the training users arranged, one padded row per arrangement
  [instances, max nodes]; `batch(users)` gathers a batch of users' rows by indexing only.
- `pack_scenes`: the general packer used for inference (a user's examples / targets).

Only submitted arrangements and placed objects are used; objects marked `held_out` in the scene
file are dropped from training data (the "unseen object" experiment).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from sim_scenes.dataset import Arrangement, Dataset, Placement
from sim_scenes.schema import Scene, SceneObject, Surface, semantic_features

if TYPE_CHECKING:
    import torch

    from model.neatnet import ObjectTable, SceneGraphs


# --- the inference API's value types ----------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    yaw: float = 0.0

    def distance(self, other: Pose) -> float:
        return math.hypot(self.x - other.x, self.y - other.y)


class PlacedPose(NamedTuple):
    """What inference reads of a `Placement`, for poses that were checked already (no validation:
    building pydantic Placements was a measurable part of a /predict request)."""

    object: str
    x: float
    y: float
    yaw: float = 0.0
    placed: bool = True


@dataclass(frozen=True)
class Example:
    """One scene as a user arranged it. Objects without a placement (or with placed=False) are
    unknown to the encoder: that is how an object is masked."""

    scene: Scene
    placements: Sequence[Placement | PlacedPose]


@dataclass(frozen=True, init=False)
class Target:
    """What to place: these objects of `scene` (the argument None: all of them, in the scene's
    order). Every method answers one; for NeatNet they form the decoder's graph.
    `observed`: objects of the graph already in place, as seen (object id -> Pose); NeatNet with
    observed_input decodes the others given them."""

    scene: Scene
    object_ids: Sequence[str]
    observed: Mapping[str, Pose] = field(default_factory=dict, hash=False)

    # Written out (init=False) so that None is the argument's "all of them" only: the field is
    # always a sequence. The dataclass still gives eq, hash, repr and replace() over the fields.
    def __init__(self, scene: Scene, object_ids: Sequence[str] | None = None, observed: Mapping[str, Pose] | None = None) -> None:
        if object_ids is None:
            object_ids = scene.object_ids
        else:
            known = scene.objects_by_id
            unknown = [o for o in object_ids if o not in known]
            if unknown:
                raise ValueError(f"scene {scene.id!r} has no objects {unknown}")
        object.__setattr__(self, "scene", scene)
        object.__setattr__(self, "object_ids", object_ids)
        object.__setattr__(self, "observed", {} if observed is None else observed)

    def objects(self) -> list[SceneObject]:
        return [self.scene.object(i) for i in self.object_ids]


@dataclass(frozen=True)
class Split:
    train: list[str]
    test: list[str]
    seed: int | None = None

    def to_dict(self) -> dict:
        return {"train": list(self.train), "test": list(self.test), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: dict) -> Split:
        return cls(list(d["train"]), list(d["test"]), d.get("seed"))


def submitted(arrangement: Arrangement) -> bool:
    return arrangement.state == "submitted"


def eligible_participants(dataset: Dataset, scenes: Iterable[str] | None = None) -> list[str]:
    """Participants with at least one submitted arrangement of `scenes` (default: all)."""
    wanted = set(scenes) if scenes is not None else None
    return [
        p.id for p in dataset.participants if any(submitted(a) and (wanted is None or a.scene in wanted) for a in p.arrangements)
    ]


def split_participants(dataset: Dataset, n_test: int = 8, seed: int = 0, scenes: Iterable[str] | None = None) -> Split:
    """Seeded split of the eligible participants (sorted ids, shuffled by `seed`). With fewer
    than 2 * n_test participants, the test share is the paper's 8/75 (at least one)."""
    ids = sorted(eligible_participants(dataset, scenes))
    if len(ids) < 2:
        raise ValueError(f"need at least 2 participants with submitted arrangements, have {len(ids)}")
    if len(ids) < 2 * n_test:
        n_test = max(1, round(len(ids) * 8 / 75))
    random.Random(seed).shuffle(ids)
    return Split(train=sorted(ids[n_test:]), test=sorted(ids[:n_test]), seed=seed)


# --- normalisation ------------------------------------------------------------------------------


MIN_ARRANGEMENTS = 5  # training arrangements of a scene for a frame of its own (Normaliser)


def own_scenes(arrangements: Mapping[str, int]) -> bool:
    """Whether most arrangements (scene id -> count) are of scenes arranged fewer than
    MIN_ARRANGEMENTS times, with at least MIN_ARRANGEMENTS such scenes: each participant arranged a
    scene of their own."""
    sparse = [n for n in arrangements.values() if 0 < n < MIN_ARRANGEMENTS]
    return len(sparse) >= MIN_ARRANGEMENTS and 2 * sum(sparse) > sum(arrangements.values())


@dataclass
class Normaliser:
    """Per scene: centre (mean training position) and scale (max distance from that centre).
    A scene not trained on (a robot's inline table) is centred on its surface's centre (0, 0) and
    scaled by its own surface: its half-diagonal times `surface_ratio`, the trained scenes' median
    ratio of scale to surface half-diagonal. Without a ratio (a checkpoint from before it) or when
    only an id is given, an unknown scene takes the largest trained scale.

    A trained scene with fewer than MIN_ARRANGEMENTS training arrangements (a study where every
    participant has a scene of their own) is held in that same surface frame: one person's mean
    and spread would give each such scene a frame of its own, and a new scene yet another.

    Lookups take a scene id or the `Scene` itself (only a Scene tells an unknown scene's surface)."""

    centres: dict[str, tuple[float, float]] = field(default_factory=dict)
    scales: dict[str, float] = field(default_factory=dict)
    surface_ratio: float | None = None

    @staticmethod
    def half_diagonal(surface: Surface) -> float:
        return 0.5 * math.hypot(surface.width, surface.depth)

    @classmethod
    def fit(
        cls,
        positions_by_scene: dict[str, np.ndarray],
        surfaces: Mapping[str, Surface] | None = None,
        arrangements: Mapping[str, int] | None = None,
    ) -> Normaliser:
        """`surfaces`: the trained scenes' surfaces (scene id -> Surface), for `surface_ratio`;
        `arrangements`: training arrangements per scene (None: every scene has enough)."""
        norm = cls()
        for scene_id, xy in positions_by_scene.items():
            if len(xy) == 0:
                continue
            centre = xy.mean(axis=0)
            scale = float(np.linalg.norm(xy - centre, axis=1).max())
            norm.centres[scene_id] = (float(centre[0]), float(centre[1]))
            norm.scales[scene_id] = scale if scale > 1e-6 else 1.0
        known = surfaces or {}
        ratios = [norm.scales[s] / cls.half_diagonal(known[s]) for s in norm.scales if s in known]
        ratio = norm.surface_ratio = float(np.median(ratios)) if ratios else None
        if ratio is None:  # no trained scene has a surface: none can be held in the surface frame
            return norm
        few = [s for s in norm.scales if s in known and (arrangements or {}).get(s, MIN_ARRANGEMENTS) < MIN_ARRANGEMENTS]
        for scene_id in few:  # the surface frame (the ratio over every scene, so also when all are few)
            norm.centres[scene_id] = (0.0, 0.0)
            norm.scales[scene_id] = ratio * cls.half_diagonal(known[scene_id])
        return norm

    def centre_scale(self, scene: str | Scene) -> tuple[np.ndarray, float]:
        scene_id = scene if isinstance(scene, str) else scene.id
        if scene_id in self.centres:
            return np.asarray(self.centres[scene_id]), self.scales[scene_id]
        if not isinstance(scene, str) and self.surface_ratio is not None:
            return np.zeros(2), self.surface_ratio * self.half_diagonal(scene.surface)
        return np.zeros(2), max(self.scales.values(), default=1.0)

    def normalise(self, scene: str | Scene, xy: np.ndarray) -> np.ndarray:
        centre, scale = self.centre_scale(scene)
        return (np.asarray(xy, dtype=np.float64) - centre) / scale

    def denormalise(self, scene: str | Scene, xy: np.ndarray) -> np.ndarray:
        centre, scale = self.centre_scale(scene)
        return np.asarray(xy, dtype=np.float64) * scale + centre

    def to_dict(self) -> dict:
        return {
            "centres": {k: list(v) for k, v in self.centres.items()},
            "scales": dict(self.scales),
            "surface_ratio": self.surface_ratio,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Normaliser:
        return cls(
            {k: (float(v[0]), float(v[1])) for k, v in d["centres"].items()},
            {k: float(v) for k, v in d["scales"].items()},
            d.get("surface_ratio"),  # (None in checkpoints from before it)
        )


# --- objects and their semantic input -------------------------------------------------------------

WordLookup = Callable[[Sequence[tuple[str, str]]], dict[str, np.ndarray]]
"""[(name, object_ref)] -> {name: vector}; raises OutOfVocabularyError."""


def object_key(scene: Scene, obj: SceneObject) -> str:
    return f"{scene.id}/{obj.id}"


@dataclass
class ObjectIndex:
    """Rows of an ObjectTable: one per distinct (scene, object)."""

    keys: list[str]
    rows: dict[str, int]
    words: np.ndarray  # [O, word_dim]
    features: np.ndarray  # [O, feature_dim]
    is_real: np.ndarray  # [O] bool

    @classmethod
    def build(
        cls, objects: Sequence[tuple[Scene, SceneObject]], word_vectors: WordLookup, word_dim: int, feature_dim: int
    ) -> ObjectIndex:
        unique: dict[str, tuple[Scene, SceneObject]] = {}
        for scene, obj in objects:
            unique.setdefault(object_key(scene, obj), (scene, obj))
        real = [(obj.name, key) for key, (scene, obj) in unique.items() if scene.kind == "real"]
        vectors = word_vectors(real) if real else {}
        n = len(unique)
        words = np.zeros((n, word_dim), np.float32)
        features = np.zeros((n, feature_dim), np.float32)
        is_real = np.zeros(n, bool)
        for row, (key, (scene, obj)) in enumerate(unique.items()):
            if scene.kind == "real":
                vec = np.asarray(vectors[obj.name], np.float32)
                if vec.shape != (word_dim,):
                    raise ValueError(f"word vector of {obj.name!r} has shape {vec.shape}, model expects ({word_dim},)")
                words[row], is_real[row] = vec, True
            else:
                features[row] = semantic_features(obj)
        keys = list(unique)
        return cls(keys, {k: i for i, k in enumerate(keys)}, words, features, is_real)

    def feature_statistics(self, rows: np.ndarray) -> dict[str, list[float]] | None:
        """Per-feature mean and standard deviation over the abstract objects among `rows` (those
        the training data holds: a held-out object is not among them), None if there are none; a
        constant feature keeps scale 1."""
        rows = rows[~self.is_real[rows]]
        features = self.features[rows]
        if len(features) == 0:
            return None
        std = features.std(axis=0)
        return {"feature_shift": features.mean(axis=0).tolist(), "feature_scale": np.where(std > 1e-6, std, 1.0).tolist()}

    def table(self, device: torch.device | str = "cpu") -> ObjectTable:
        import torch  # noqa: PLC0415 torch only where a network runs

        from model.neatnet import ObjectTable  # noqa: PLC0415 keeps torch out of this module's imports

        return ObjectTable(
            torch.as_tensor(self.words, device=device),
            torch.as_tensor(self.features, device=device),
            torch.as_tensor(self.is_real, device=device),
        )


# --- packing scenes into padded tensors ----------------------------------------------------------


@dataclass
class SceneInstance:
    """One scene graph of one user: object rows, their (normalised) positions, which are known."""

    user: int
    rows: list[int] | np.ndarray  # ObjectIndex rows; the int64 array a batch table gives (model/checkpoint.py)
    pos: np.ndarray  # [n, P]
    known: np.ndarray  # [n] bool: visible to the encoder


def known_instance(
    user: int,
    scene: Scene,
    placements: Sequence[Placement | PlacedPose],
    index: ObjectIndex,
    normaliser: Normaliser,
    position_size: int,
    drop_held_out: bool = False,
) -> SceneInstance:
    """The placed objects of one arrangement as encoder nodes, in the scene's object order:
    normalised (x, y[, sin, cos]) [n, P], all visible. Vectorised over the objects."""
    placed = {p.object: p for p in placements if p.placed}
    objs = [o for o in scene.objects if o.id in placed and not (drop_held_out and o.held_out)]
    poses = np.array([(placed[o.id].x, placed[o.id].y, placed[o.id].yaw) for o in objs], np.float64).reshape(-1, 3)
    pos = normaliser.normalise(scene, poses[:, :2])
    if position_size == 4:
        pos = np.concatenate([pos, np.sin(poses[:, 2:]), np.cos(poses[:, 2:])], axis=1)
    rows = [index.rows[object_key(scene, o)] for o in objs]
    return SceneInstance(user, rows, pos.astype(np.float32), np.ones(len(objs), bool))


def pack_scenes(
    instances: Sequence[SceneInstance], num_users: int, position_size: int, max_nodes: int | None = None
) -> SceneGraphs:
    import torch  # noqa: PLC0415 torch only where a network runs

    from model.neatnet import SceneGraphs  # noqa: PLC0415 keeps torch out of this module's imports

    n_max = max_nodes if max_nodes is not None else max([len(i.rows) for i in instances] + [1])
    s = len(instances)
    node_object = np.zeros((s, n_max), np.int64)
    pos = np.zeros((s, n_max, position_size), np.float32)
    present = np.zeros((s, n_max), bool)
    visible = np.zeros((s, n_max), bool)
    for k, inst in enumerate(instances):
        n = len(inst.rows)
        node_object[k, :n] = inst.rows
        present[k, :n] = True
        if n:
            pos[k, :n] = inst.pos
            visible[k, :n] = inst.known
    return SceneGraphs(
        torch.from_numpy(node_object),
        torch.from_numpy(pos),
        torch.from_numpy(present),
        torch.from_numpy(visible),
        torch.as_tensor([i.user for i in instances], dtype=torch.long),
        num_users,
    )


@dataclass
class TrainingTensors:
    """The scenes the training users really arranged, one row ("instance") per (user, scene)
    arrangement, padded to the largest scene: [I, N]. A user's instances are consecutive
    (`user_start`), so a batch of users is a gather of their rows and costs what they arranged:
    no slot for a scene a user did not arrange."""

    participant_ids: list[str]
    scene_ids: list[str]
    node_object: torch.Tensor  # [I, N] long, ObjectIndex row
    pos: torch.Tensor  # [I, N, P] clean normalised positions
    present: torch.Tensor  # [I, N] bool
    instance_scene: torch.Tensor  # [I] long, index into scene_ids
    user_start: torch.Tensor  # [U + 1] long: user u's instances are user_start[u]:user_start[u + 1]
    noise_std: torch.Tensor  # [K] Gaussian position noise per scene

    @property
    def num_users(self) -> int:
        return len(self.participant_ids)

    @property
    def num_instances(self) -> int:
        return self.node_object.shape[0]

    def to(self, device) -> TrainingTensors:
        return TrainingTensors(
            self.participant_ids,
            self.scene_ids,
            *(
                t.to(device)
                for t in (self.node_object, self.pos, self.present, self.instance_scene, self.user_start, self.noise_std)
            ),
        )

    def instances(self, users: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """users [B] -> (their instance rows in that user order [S], scenes per user [B]);
        vectorised: a ragged arange built with repeat_interleave."""
        import torch  # noqa: PLC0415 torch only where a network runs

        first, counts = self.user_start[users], self.user_start[users + 1] - self.user_start[users]
        offsets = torch.cumsum(counts, 0) - counts  # where each user's block starts in the output
        rows = torch.arange(int(counts.sum()), device=users.device) + torch.repeat_interleave(first - offsets, counts)
        return rows, counts

    def batch(self, users: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """users [B] -> node_object [S, N], pos [S, N, P], present [S, N], scene_user [S] (0..B-1)
        for the S scenes these users arranged."""
        import torch  # noqa: PLC0415 torch only where a network runs

        rows, counts = self.instances(users)
        scene_user = torch.repeat_interleave(torch.arange(users.shape[0], device=users.device), counts)
        return self.node_object[rows], self.pos[rows], self.present[rows], scene_user


def training_positions(dataset: Dataset, participant_ids: Sequence[str], scene_ids: Sequence[str]) -> dict[str, np.ndarray]:
    """scene id -> [M, 2] all placed (x, y) of the given participants (for Normaliser.fit)."""
    wanted, ids = set(scene_ids), set(participant_ids)
    out: dict[str, list] = {s: [] for s in scene_ids}
    for p in dataset.participants:
        if p.id not in ids:
            continue
        for a in p.arrangements:
            if submitted(a) and a.scene in wanted:
                held = {o.id for o in dataset.scene(a.scene).objects if o.held_out}
                out[a.scene] += [(pl.x, pl.y) for pl in a.placements if pl.placed and pl.object not in held]
    return {s: np.asarray(v, np.float64).reshape(-1, 2) for s, v in out.items()}


def arrangement_counts(dataset: Dataset, participant_ids: Sequence[str], scene_ids: Sequence[str]) -> dict[str, int]:
    """scene id -> submitted arrangements of it by the given participants (for Normaliser.fit)."""
    wanted, ids = set(scene_ids), set(participant_ids)
    counts = dict.fromkeys(scene_ids, 0)
    for p in dataset.participants:
        if p.id in ids:
            for a in p.arrangements:
                if submitted(a) and a.scene in wanted:
                    counts[a.scene] += 1
    return counts


def build_training_tensors(
    dataset: Dataset,
    participant_ids: Sequence[str],
    scene_ids: Sequence[str],
    normaliser: Normaliser,
    index: ObjectIndex,
    position_size: int,
    noise_for_scene: Callable[[str], float],
    drop_held_out: bool = True,
) -> TrainingTensors:
    """One instance per submitted arrangement (of `scene_ids`, with a placed object) of each user."""
    import torch  # noqa: PLC0415 torch only where a network runs

    by_id = {p.id: p for p in dataset.participants}
    scenes = [dataset.scene(s) for s in scene_ids]
    instances: list[SceneInstance] = []
    scene_of: list[int] = []
    counts = np.zeros(len(participant_ids), np.int64)
    for u, pid in enumerate(participant_ids):
        arrangements = {a.scene: a for a in by_id[pid].arrangements if submitted(a)}
        for k, scene in enumerate(scenes):
            if scene.id in arrangements:
                inst = known_instance(
                    u, scene, arrangements[scene.id].placements, index, normaliser, position_size, drop_held_out
                )
                if len(inst.rows):
                    instances.append(inst)
                    scene_of.append(k)
                    counts[u] += 1
    graphs = pack_scenes(instances, len(participant_ids), position_size)
    return TrainingTensors(
        list(participant_ids),
        list(scene_ids),
        graphs.node_object,
        graphs.pos,
        graphs.present,
        torch.as_tensor(scene_of, dtype=torch.long),
        torch.from_numpy(np.concatenate([[0], np.cumsum(counts)])),
        torch.tensor([noise_for_scene(s) for s in scene_ids], dtype=torch.float32),
    )
