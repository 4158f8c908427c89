"""Simulated participants: people with latent, ground-truth tidying preferences.

A `Profile` holds one simulated person's preferences. `ideal_arrangement` turns a profile and
any scene into the noise-free arrangement that person would call tidy (the ground truth the
experiments score against); `noisy_arrangement` adds that person's placement noise, which is
what they submit. `simulate_dataset` builds a whole study as a `Dataset` plus a `Truth` sidecar
(profiles and ideals), which is kept apart from the dataset because a real dataset has none.

The generative model, its distributions and what they imply for the experiments are described
in docs/simulated-participants.md; keep the two in step.

Coordinates as in `sim_scenes.schema`: metres, origin at the surface centre, +x right, +y away
from the participant. Layout rules below work in "dominant-side" coordinates u = x * hand_sign
(+u is the dominant hand's side), so handedness mirrors everything the rules place.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Literal

import numpy as np

from sim_scenes.catalog import catalog, get_scene
from sim_scenes.dataset import Arrangement, Dataset, Participant, Placement, StudyInfo
from sim_scenes.schema import SHAPES, Scene, SceneObject, Surface, hex_to_rgb
from sim_scenes.truth import V1_LABELS, ParticipantTruth, Sidecar, load_sidecar, save_sidecar

DRAFTS_PER_SCENE = 2

# Objects whose footprint is the same at every yaw: no yaw preference, no yaw noise.
ROUND_SHAPES = frozenset({"cylinder", "sphere", "cone", "torus"})
# Abstract groups are ordered by this rank (then flipped by the profile's `group_flip`), so a
# person's "which group goes first" is consistent across scenes with different shapes.
SHAPE_RANK = {shape: i for i, shape in enumerate(("box", "cylinder", "cone", "sphere", "capsule", "torus", "other"))}
assert set(SHAPE_RANK) == set(SHAPES)
MIN_EDGE_MARGIN = 0.01  # m, nothing is placed closer than this to the surface edge
MIN_CLEARANCE = 0.003  # m, footprints are kept at least this far apart


# --- profiles --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProfileConfig:
    """The population's distribution of preferences (docs/simulated-participants.md)."""

    p_left_handed: float = 0.12
    p_group_by_colour: float = 0.5
    p_lines_along_x: float = 0.5
    p_ascending: float = 0.5
    p_group_flip: float = 0.5
    p_compact: float = 0.5
    compact_gap: tuple[float, float] = (0.01, 0.03)  # m, uniform
    spacious_gap: tuple[float, float] = (0.04, 0.07)  # m, uniform
    offset_sd: tuple[float, float] = (0.04, 0.02)  # m, normal sd of the personal (x, y) offset
    offset_limit: tuple[float, float] = (0.08, 0.04)  # m, the offset is clipped to +-limit
    noise_sigma: tuple[float, float] = (0.01, 0.03)  # m, uniform, placement noise sd per axis
    p_sloppy: float = 0.08
    sloppy_sigma: tuple[float, float] = (0.04, 0.07)  # m, uniform, a sloppy participant's noise sd
    yaw_sigma_per_metre: float = 2.5  # yaw noise sd (rad) = this * noise sigma: 0.025-0.075 rad


@dataclass(frozen=True)
class Profile:
    """One simulated participant's latent preferences (the ground truth)."""

    handedness: Literal["right", "left"]
    grouping: Literal["colour", "shape"]  # abstract scenes: what splits the two lines
    line_axis: Literal["x", "y"]  # abstract scenes: lines run left-right (x) or away from the person (y)
    size_order: Literal["ascending", "descending"]  # along a line / row: small first or large first
    group_flip: bool  # abstract scenes: swaps which group takes the first line
    spacing: Literal["compact", "spacious"]
    gap: float  # m, the gap this person leaves between neighbouring objects
    offset: tuple[float, float]  # m, where this person centres things relative to the surface centre
    noise_sigma: float  # m, sd of placement noise per axis
    sloppy: bool
    yaw_sigma: float  # rad

    @property
    def hand_sign(self) -> int:
        """+1 if the dominant side is +x (right-handed), -1 if it is -x."""
        return 1 if self.handedness == "right" else -1

    @property
    def edge_margin(self) -> float:
        """How far from the surface edges this person keeps things."""
        return 0.02 + self.gap

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, object]) -> Profile:
        values = dict(data)
        values["offset"] = tuple(values["offset"])  # type: ignore[arg-type]
        return cls(**values)  # type: ignore[arg-type]


def sample_profile(rng: np.random.Generator, config: ProfileConfig = ProfileConfig()) -> Profile:
    """Draw one profile. Every factor is drawn independently, always in the same order."""
    left = rng.random() < config.p_left_handed
    colour = rng.random() < config.p_group_by_colour
    along_x = rng.random() < config.p_lines_along_x
    ascending = rng.random() < config.p_ascending
    flip = bool(rng.random() < config.p_group_flip)
    compact = rng.random() < config.p_compact
    gap = float(rng.uniform(*(config.compact_gap if compact else config.spacious_gap)))
    offset = tuple(
        float(np.clip(rng.normal(0.0, sd), -limit, limit)) for sd, limit in zip(config.offset_sd, config.offset_limit)
    )
    sloppy = rng.random() < config.p_sloppy
    sigma = float(rng.uniform(*(config.sloppy_sigma if sloppy else config.noise_sigma)))
    return Profile(
        handedness="left" if left else "right",
        grouping="colour" if colour else "shape",
        line_axis="x" if along_x else "y",
        size_order="ascending" if ascending else "descending",
        group_flip=flip,
        spacing="compact" if compact else "spacious",
        gap=gap,
        offset=offset,  # type: ignore[arg-type]
        noise_sigma=sigma,
        sloppy=bool(sloppy),
        yaw_sigma=config.yaw_sigma_per_metre * sigma,
    )


def _participant_rngs(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for participant `index`'s profile and placement noise. Keyed by the
    index, so participant 7 is the same person whether 10 or 75 are simulated."""
    profile_seq, noise_seq = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(2)
    return np.random.default_rng(profile_seq), np.random.default_rng(noise_seq)


def sample_profiles(n: int, seed: int, config: ProfileConfig = ProfileConfig()) -> list[Profile]:
    return [sample_profile(_participant_rngs(seed, i)[0], config) for i in range(n)]


# --- footprints and physical plausibility ----------------------------------------------------


def _is_round(obj: SceneObject) -> bool:
    return obj.shape in ROUND_SHAPES


def half_extents(obj: SceneObject, yaw: float) -> tuple[float, float]:
    """Half extents (x, y) of the axis-aligned box around the object's footprint at `yaw`.
    Round objects use their footprint square at any yaw."""
    if _is_round(obj):
        yaw = 0.0
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    sx, sy = obj.size[0], obj.size[1]
    return 0.5 * (c * sx + s * sy), 0.5 * (s * sx + c * sy)


def _clamp_inside(x: np.ndarray, y: np.ndarray, hx: np.ndarray, hy: np.ndarray, surface: Surface) -> None:
    # An object wider than the surface is centred rather than clamped past both edges.
    limit_x = np.maximum(surface.width / 2 - MIN_EDGE_MARGIN - hx, 0.0)
    limit_y = np.maximum(surface.depth / 2 - MIN_EDGE_MARGIN - hy, 0.0)
    np.clip(x, -limit_x, limit_x, out=x)
    np.clip(y, -limit_y, limit_y, out=y)


def settle(
    objects: list[SceneObject], x: np.ndarray, y: np.ndarray, yaw: np.ndarray, surface: Surface, iterations: int = 400
) -> tuple[np.ndarray, np.ndarray]:
    """Make an arrangement physically plausible: every footprint inside the surface, no two
    footprints overlapping. Overlapping pairs are nudged apart along the axis of least
    penetration (half each; after half the iterations along the surface's longer side), then
    clamped inside; repeated until nothing overlaps. Objects
    that already fit are not moved. Deterministic. On a surface too crowded for its objects
    overlaps can remain after `iterations`; the tests check every catalogue scene."""
    x, y = x.astype(float).copy(), y.astype(float).copy()
    ext = np.array([half_extents(o, float(a)) for o, a in zip(objects, yaw)])
    hx, hy = ext[:, 0], ext[:, 1]
    n = len(objects)
    upper = np.triu(np.ones((n, n), dtype=bool), k=1)
    for step in range(iterations):
        _clamp_inside(x, y, hx, hy, surface)
        dx = x[None, :] - x[:, None]  # dx[i, j] = x_j - x_i
        dy = y[None, :] - y[:, None]
        pen_x = hx[:, None] + hx[None, :] + MIN_CLEARANCE - np.abs(dx)
        pen_y = hy[:, None] + hy[None, :] + MIN_CLEARANCE - np.abs(dy)
        overlap = (pen_x > 0) & (pen_y > 0) & upper
        if not overlap.any():
            break
        # least penetration first; a pair still jammed halfway through (an edge keeps clamping
        # it back) is pushed along the surface's longer side, where there is room
        along_x = pen_x <= pen_y if step < iterations // 2 else np.full_like(overlap, surface.width >= surface.depth)
        # ties (coincident centres) break by index so the push direction is deterministic
        sign_x = np.where(dx == 0, 1.0, np.sign(dx))
        sign_y = np.where(dy == 0, 1.0, np.sign(dy))
        push_x = np.where(overlap & along_x, 0.5 * (pen_x + 1e-4) * sign_x, 0.0)
        push_y = np.where(overlap & ~along_x, 0.5 * (pen_y + 1e-4) * sign_y, 0.0)
        # i moves away from j by -push, j moves by +push
        x += push_x.sum(axis=0) - push_x.sum(axis=1)
        y += push_y.sum(axis=0) - push_y.sum(axis=1)
    _clamp_inside(x, y, hx, hy, surface)
    return x, y


# --- real scenes: relational layout rules ----------------------------------------------------


@dataclass(frozen=True)
class Role:
    """Where one kind of object goes, for a right-handed person (+u = dominant side).

    x: "centre" | "dominant_edge" | "nondominant_edge" | "dominant_of:ROLE" | "nondominant_of:ROLE" | "at:ROLE"
    y: "front_edge" | "back_edge" | "behind:ROLE" | "front_of:ROLE" | "at:ROLE"
    yaw: "fixed" (0) | "handle" (local +x, where handles and lamp arms point, towards the
    dominant side: yaw 0 for right-handers, pi for left-handers).
    A reference to a role that is absent from the scene is replaced by that role's own rule.
    """

    name: str
    words: frozenset[str]
    builders: frozenset[str]
    x: str
    y: str
    yaw: str = "fixed"


def _role(name: str, words: str, builders: str, x: str, y: str, yaw: str = "fixed") -> Role:
    return Role(name, frozenset(words.split()), frozenset(builders.split()), x, y, yaw)


@dataclass(frozen=True)
class RuleSet:
    """Rules for one kind of scene; active in a scene containing an object of the `root` role."""

    name: str
    root: str
    roles: tuple[Role, ...]


DINING = RuleSet(
    "dining",
    root="plate",
    roles=(
        _role("plate", "plate", "plate", "centre", "front_edge"),
        _role("fork", "fork", "fork", "nondominant_of:plate", "at:plate"),
        _role("napkin", "napkin serviette", "napkin", "nondominant_of:fork", "at:plate"),
        _role("knife", "knife", "knife", "dominant_of:plate", "at:plate"),
        _role("spoon", "spoon", "spoon", "dominant_of:knife", "at:plate"),
        _role("glass", "glass", "glass", "at:knife", "behind:plate"),
        _role("cup", "cup teacup", "cup", "dominant_of:glass", "behind:plate", yaw="handle"),
        _role("bowl", "bowl", "bowl", "at:plate", "behind:plate"),
        _role("salt", "salt", "", "nondominant_of:bowl", "behind:plate"),
        _role("pepper", "pepper", "", "nondominant_of:salt", "behind:plate"),
    ),
)

OFFICE = RuleSet(
    "office",
    root="keyboard",
    roles=(
        # listed before "computer" so that "laptop computer", "computer mouse" and
        # "computer monitor" find their own role first
        # a laptop on a desk that has a keyboard, mouse and monitor is used as a second screen: it
        # stands in the screen row, level with the monitor, on the side away from the mouse hand
        # (by its function and its size - too large for the keyboard row - not by any model)
        _role("laptop", "laptop notebook", "laptop", "nondominant_of:monitor", "at:monitor"),
        _role("mouse", "mouse", "mouse", "dominant_of:keyboard", "at:keyboard"),
        _role("monitor", "monitor screen display", "monitor", "at:keyboard", "behind:keyboard"),
        _role("keyboard", "keyboard", "keyboard", "centre", "front_edge"),
        _role("computer", "computer tower pc", "desktop_tower", "dominant_edge", "back_edge"),
        _role("lamp", "lamp", "lamp", "nondominant_edge", "back_edge", yaw="handle"),
        _role("notepad", "notepad notebook pad", "notepad", "dominant_of:mouse", "at:keyboard"),
        _role("pen", "pen", "pen", "dominant_of:notepad", "at:keyboard"),
        _role("pencil", "pencil", "pencil", "dominant_of:pen", "at:keyboard"),
        _role("mug", "mug", "mug", "dominant_of:monitor", "at:monitor", yaw="handle"),
        _role("books", "books book", "books", "nondominant_of:monitor", "back_edge"),
    ),
)

RULE_SETS = (DINING, OFFICE)


def _words(obj: SceneObject) -> set[str]:
    return set(obj.name.lower().split())


def match_roles(scene: Scene) -> dict[str, tuple[RuleSet, Role]]:
    """Object id -> (rule set, role) for every object a rule set knows; the rest are laid out
    by the generic row rule. A builder match wins over a name-word match; each role takes at
    most one object (a second mug goes to the rows)."""
    assigned: dict[str, tuple[RuleSet, Role]] = {}
    taken: set[tuple[str, str]] = set()
    for by_builder in (True, False):
        for rule_set in RULE_SETS:
            for role in rule_set.roles:
                for obj in scene.objects:
                    if obj.id in assigned or (rule_set.name, role.name) in taken:
                        continue
                    hit = obj.mesh.builder in role.builders if by_builder else bool(_words(obj) & role.words)
                    if hit:
                        assigned[obj.id] = (rule_set, role)
                        taken.add((rule_set.name, role.name))
    active = {rs.name for rs, role in assigned.values() if role.name == rs.root}
    return {oid: (rs, role) for oid, (rs, role) in assigned.items() if rs.name in active}


class _RoleLayout:
    """Evaluates the relational rules of the matched objects of one scene for one profile."""

    def __init__(self, profile: Profile, scene: Scene, matched: dict[str, tuple[RuleSet, Role]]) -> None:
        self.p, self.scene = profile, scene
        self.by_role = {(rs.name, role.name): scene.object(oid) for oid, (rs, role) in matched.items()}
        self.all_roles = {(rs.name, r.name): r for rs in RULE_SETS for r in rs.roles}
        self.u: dict[str, float] = {}
        self.y: dict[str, float] = {}

    def yaw(self, role: Role) -> float:
        return 0.0 if role.yaw == "fixed" or self.p.hand_sign > 0 else math.pi

    def _ext(self, obj: SceneObject, role: Role) -> tuple[float, float]:
        return half_extents(obj, self.yaw(role))

    def place(self, rule_set: RuleSet, role: Role) -> tuple[float, float]:
        obj = self.by_role[(rule_set.name, role.name)]
        if obj.id not in self.u:
            hu, hy = self._ext(obj, role)
            self.u[obj.id] = self._u(rule_set, role.x, hu)
            self.y[obj.id] = self._y(rule_set, role.y, hy)
        return self.u[obj.id], self.y[obj.id]

    def _ref(self, rule_set: RuleSet, spec: str) -> tuple[SceneObject | None, Role]:
        role = self.all_roles[(rule_set.name, spec.split(":", 1)[1])]
        return self.by_role.get((rule_set.name, role.name)), role

    def _u(self, rule_set: RuleSet, spec: str, hu: float) -> float:
        p, half_w = self.p, self.scene.surface.width / 2
        if spec == "centre":
            return p.hand_sign * p.offset[0]
        if spec == "dominant_edge":
            return half_w - p.edge_margin - hu
        if spec == "nondominant_edge":
            return -(half_w - p.edge_margin - hu)
        ref, ref_role = self._ref(rule_set, spec)
        if ref is None:  # absent: take the missing object's place
            return self._u(rule_set, ref_role.x, hu)
        ref_u, _ = self.place(rule_set, ref_role)
        ref_hu = self._ext(ref, ref_role)[0]
        kind = spec.split(":", 1)[0]
        if kind == "at":
            return ref_u
        step = ref_hu + p.gap + hu
        return ref_u + step if kind == "dominant_of" else ref_u - step

    def _y(self, rule_set: RuleSet, spec: str, hy: float) -> float:
        p, half_d = self.p, self.scene.surface.depth / 2
        if spec == "front_edge":
            return -half_d + max(p.edge_margin + p.offset[1], MIN_EDGE_MARGIN) + hy
        if spec == "back_edge":
            return half_d - p.edge_margin - hy
        ref, ref_role = self._ref(rule_set, spec)
        if ref is None:
            return self._y(rule_set, ref_role.y, hy)
        _, ref_y = self.place(rule_set, ref_role)
        ref_hy = self._ext(ref, ref_role)[1]
        kind = spec.split(":", 1)[0]
        if kind == "at":
            return ref_y
        step = ref_hy + p.gap + hy
        return ref_y + step if kind == "behind" else ref_y - step


def _size_key(obj: SceneObject) -> tuple[float, str]:
    return (obj.size[0] * obj.size[1] * obj.size[2], obj.id)


TALL = 0.15  # m: objects at least this tall stand behind the shorter ones, which they would hide
HANDLED_WORDS = frozenset({"mug", "cup", "teacup", "jug", "kettle", "teapot", "pan", "saucepan", "pitcher"})


def _kind_word(obj: SceneObject) -> str:
    """What kind of thing an object is, by its name: the last word ("shampoo bottle" -> bottle)."""
    words = obj.name.lower().split()
    return words[-1] if words else obj.id


def _row_yaw(profile: Profile, obj: SceneObject) -> float:
    """Generic rows turn a handled thing's handle (local +x) to the dominant side and lay elongated
    things (toothbrush, comb...) along the row."""
    if _words(obj) & HANDLED_WORDS:
        return 0.0 if profile.hand_sign > 0 else math.pi
    return math.pi / 2 if not _is_round(obj) and obj.size[1] > 1.5 * obj.size[0] else 0.0


def _row_material(profile: Profile, objects: list[SceneObject]) -> list[SceneObject]:
    """The objects in the order rows take them: tall ones first, so no short object stands behind
    a tall one. Among each, things of the same kind (`_kind_word`) stay side by side as one
    block; blocks (by total volume) and their members follow the person's size order."""
    descending = profile.size_order == "descending"
    ordered: list[SceneObject] = []
    for tall in (True, False):
        blocks: dict[str, list[SceneObject]] = {}
        for obj in objects:
            if (obj.size[2] >= TALL) == tall:
                blocks.setdefault(_kind_word(obj), []).append(obj)
        members = [sorted(block, key=_size_key, reverse=descending) for block in blocks.values()]
        members.sort(key=lambda block: (sum(_size_key(o)[0] for o in block), block[0].id), reverse=descending)
        ordered += [o for block in members for o in block]
    return ordered


def _rows_layout(profile: Profile, surface: Surface, objects: list[SceneObject]) -> dict[str, tuple[float, float, float]]:
    """The generic rule for objects no rule set knows (docs/simulated-participants.md): rows
    parallel to the back edge, filled from the back in `_row_material` order; each row runs from
    the person's non-dominant to their dominant side, centred on their x offset, and wraps when
    the next object would not fit the surface."""
    usable = surface.width - 2 * profile.edge_margin
    rows: list[list[SceneObject]] = []
    length = 0.0
    for obj in _row_material(profile, objects):
        width = 2 * half_extents(obj, _row_yaw(profile, obj))[0]
        if rows and length + profile.gap + width <= usable:
            rows[-1].append(obj)
            length += profile.gap + width
        else:
            rows.append([obj])
            length = width
    placed: dict[str, tuple[float, float, float]] = {}
    back = surface.depth / 2 - profile.edge_margin
    for row in rows:
        exts = [half_extents(o, _row_yaw(profile, o)) for o in row]
        total = sum(2 * hu for hu, _ in exts) + profile.gap * (len(row) - 1)
        u = profile.hand_sign * profile.offset[0] - total / 2
        for obj, (hu, hy) in zip(row, exts):
            u += hu
            placed[obj.id] = (profile.hand_sign * u, back - hy, _row_yaw(profile, obj))
            u += hu + profile.gap
        back -= 2 * max(hy for _, hy in exts) + profile.gap
    return placed


def _real_layout(profile: Profile, scene: Scene) -> dict[str, tuple[float, float, float]]:
    matched = match_roles(scene)
    layout = _RoleLayout(profile, scene, matched)
    poses: dict[str, tuple[float, float, float]] = {}
    for oid, (rule_set, role) in matched.items():
        u, y = layout.place(rule_set, role)
        poses[oid] = (profile.hand_sign * u, y, layout.yaw(role))
    rest = [o for o in scene.objects if o.id not in matched]
    poses.update(_rows_layout(profile, scene.surface, rest))
    return poses


# --- abstract scenes: lines ------------------------------------------------------------------


def _hue(colour: str) -> float:
    r, g, b = hex_to_rgb(colour)
    return math.atan2(math.sqrt(3) * (g - b), 2 * r - g - b) % (2 * math.pi)


def abstract_groups(profile: Profile, scene: Scene) -> list[list[SceneObject]]:
    """The person's groups in order: by their chosen attribute (or the other one if theirs
    does not split this scene), ordered by shape rank or hue, reversed if `group_flip`."""

    def split(attribute: str) -> list[list[SceneObject]]:
        key = (lambda o: (SHAPE_RANK[o.shape], o.shape)) if attribute == "shape" else (lambda o: (_hue(o.colour), o.colour.lower()))
        groups: dict[object, list[SceneObject]] = {}
        for obj in scene.objects:
            groups.setdefault(key(obj), []).append(obj)
        return [groups[k] for k in sorted(groups)]

    groups = split(profile.grouping)
    if len(groups) == 1:
        groups = split("shape" if profile.grouping == "colour" else "colour")
    return groups[::-1] if profile.group_flip else groups


def _lines_layout(profile: Profile, scene: Scene) -> dict[str, tuple[float, float, float]]:
    """Abstract rule: one straight line per group, objects centred on it in size order with
    the person's gap; lines side by side, the whole block centred on the person's offset."""
    along_x = profile.line_axis == "x"
    surface = scene.surface
    room = (surface.width if along_x else surface.depth) - 2 * MIN_EDGE_MARGIN
    lines = []
    for group in abstract_groups(profile, scene):
        ordered = sorted(group, key=_size_key, reverse=profile.size_order == "descending")
        exts = [half_extents(o, 0.0) for o in ordered]
        along = [e[0] if along_x else e[1] for e in exts]
        across = [e[1] if along_x else e[0] for e in exts]
        # a line too long for the surface closes up its gaps (down to 5 mm) rather than spill over
        gap = profile.gap
        if len(ordered) > 1:
            gap = max(0.005, min(gap, (room - 2 * sum(along)) / (len(ordered) - 1)))
        lines.append((ordered, along, max(across), gap))
    line_gap = 2 * profile.gap + 0.04
    block = sum(2 * half for *_, half, _ in lines) + line_gap * (len(lines) - 1)
    offset_along, offset_across = profile.offset if along_x else profile.offset[::-1]
    across_pos = offset_across - block / 2
    poses: dict[str, tuple[float, float, float]] = {}
    for ordered, along, half_across, gap in lines:
        across_pos += half_across
        total = 2 * sum(along) + gap * (len(ordered) - 1)
        pos = offset_along - total / 2
        for obj, half in zip(ordered, along):
            pos += half
            poses[obj.id] = (pos, across_pos, 0.0) if along_x else (across_pos, pos, 0.0)
            pos += half + gap
        across_pos += half_across + line_gap
    return poses


# --- arrangements ----------------------------------------------------------------------------


def _placements(scene: Scene, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> list[Placement]:
    wrapped = (yaw + math.pi) % (2 * math.pi) - math.pi  # (-pi, pi]
    wrapped = np.where(wrapped == -math.pi, math.pi, wrapped)
    return [
        Placement(object=o.id, x=float(a), y=float(b), z=0.0, yaw=float(c), placed=True)
        for o, a, b, c in zip(scene.objects, x, y, wrapped)
    ]


def _ideal_arrays(profile: Profile, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    poses = _lines_layout(profile, scene) if scene.kind == "abstract" else _real_layout(profile, scene)
    x, y, yaw = (np.array([poses[o.id][k] for o in scene.objects]) for k in range(3))
    x, y = settle(scene.objects, x, y, yaw, scene.surface)
    return x, y, yaw


def ideal_arrangement(profile: Profile, scene: Scene) -> list[Placement]:
    """The noise-free arrangement this person finds tidy: every object of the scene (held-out
    ones included) placed, inside the surface and not overlapping. Works for any scene: known
    objects follow the dining/office rules, abstract scenes the line rule, anything else the
    generic row rule."""
    return _placements(scene, *_ideal_arrays(profile, scene))


def noisy_arrangement(profile: Profile, scene: Scene, rng: np.random.Generator) -> list[Placement]:
    """What this person submits: the ideal plus Gaussian placement noise (sd `noise_sigma` per
    axis; yaw noise for non-round objects), made physically plausible again by `settle`."""
    x, y, yaw = _ideal_arrays(profile, scene)
    n = len(scene.objects)
    x = x + rng.normal(0.0, profile.noise_sigma, n)
    y = y + rng.normal(0.0, profile.noise_sigma, n)
    turn = rng.normal(0.0, profile.yaw_sigma, n)
    round_mask = np.array([_is_round(o) for o in scene.objects])
    yaw = yaw + np.where(round_mask, 0.0, turn)
    x, y = settle(scene.objects, x, y, yaw, scene.surface)
    return _placements(scene, x, y, yaw)


def draft_steps(final: list[Placement], steps: int = DRAFTS_PER_SCENE) -> list[list[Placement]]:
    """Intermediate saves on the way to `final`, like a browser's autosave: draft k has the
    first k/(steps+1) of the objects placed where they end up; the rest wait in the inventory."""
    drafts = []
    for k in range(1, steps + 1):
        count = max(1, (len(final) * k) // (steps + 1))
        drafts.append([pl if i < count else pl.model_copy(update={"placed": False}) for i, pl in enumerate(final)])
    return drafts


# --- errors and the proxy rating -------------------------------------------------------------


def arrangement_error_cm(predicted: list[Placement], truth: list[Placement], objects: list[str] | None = None) -> float:
    """Mean Euclidean (x, y) distance in centimetres between the two arrangements' positions of
    `objects` (default: every object placed in `truth`). An object missing or unplaced in
    `predicted` is an error (ValueError): a method must place everything it is asked to."""
    pred = {p.object: p for p in predicted}
    targets = objects if objects is not None else [t.object for t in truth if t.placed]
    true = {t.object: t for t in truth}
    distances = []
    for oid in targets:
        if oid not in pred or not pred[oid].placed:
            raise ValueError(f"object {oid!r} is not placed in the predicted arrangement")
        distances.append(math.hypot(pred[oid].x - true[oid].x, pred[oid].y - true[oid].y))
    return 100.0 * float(np.mean(distances)) if distances else 0.0


PROXY_RATING_SCALE_CM = 10.0


def proxy_rating(error_cm: float, scale_cm: float = PROXY_RATING_SCALE_CM) -> float:
    """Stand-in for a simulated participant's 0-10 tidiness rating of an arrangement:
    `10 * exp(-error_cm / scale_cm)`, where `error_cm` is the arrangement's mean position error
    against the participant's ideal (`arrangement_error_cm`). 0 cm -> 10; with the default
    scale of 10 cm: 2 cm -> 8.2, 5 cm -> 6.1, 10 cm -> 3.7, 20 cm -> 1.4, never below 0.
    Monotone and smooth, so it ranks methods exactly as mean error does; its absolute values
    are a modelling choice, not calibrated against people (docs/simulated-participants.md)."""
    if not math.isfinite(error_cm) or error_cm < 0:
        raise ValueError(f"error_cm must be a finite, non-negative number, got {error_cm!r}")
    return float(10.0 * math.exp(-error_cm / scale_cm))


# --- datasets and the ground-truth sidecar ---------------------------------------------------


def external_id(index: int) -> str:
    return f"sim-{index + 1:04d}"


@dataclass
class Truth:
    """The ground truth of a simulated study, stored apart from its dataset: each simulated
    participant's profile and their ideal arrangement of every catalogue scene (and every
    study scene), keyed by external id. `participant_ids` maps external ids to the ids the
    server gave (the dataset's `Participant.id`). Saved as the generic sidecar
    (`sim_scenes.truth`): the profile's categorical factors become its labels."""

    study: str
    seed: int
    config: ProfileConfig
    profiles: dict[str, Profile]
    ideals: dict[str, dict[str, list[Placement]]]
    participant_ids: dict[str, str] = field(default_factory=dict)
    scene_labels: dict[str, list[str]] = field(default_factory=dict)

    def ideal(self, external: str, scene_id: str) -> list[Placement]:
        return self.ideals[external][scene_id]

    def by_participant_id(self) -> dict[str, str]:
        """Dataset participant id -> external id."""
        return {pid: ext for ext, pid in self.participant_ids.items()}

    def sidecar(self) -> Sidecar:
        people = [
            ParticipantTruth(participant_id=self.participant_ids.get(ext), external_id=ext, labels=profile_labels(profile),
                             ideal=self.ideals[ext], profile=profile.to_json())
            for ext, profile in self.profiles.items()
        ]
        generator = {"name": "tidysim simulate", "seed": self.seed, "config": asdict(self.config)}
        return Sidecar(study=self.study, generator=generator, scene_labels=self.scene_labels, participants=people)

    def to_json(self) -> dict[str, object]:
        return self.sidecar().model_dump(mode="json", exclude_none=True)

    @classmethod
    def from_sidecar(cls, sidecar: Sidecar) -> Truth:
        """Back from a sidecar this simulator wrote (it keeps each participant's profile)."""
        people = {p.external_id: p for p in sidecar.participants if p.external_id and p.profile is not None}
        if len(people) != len(sidecar.participants):
            raise ValueError("not written by tidysim simulate: every participant needs an external_id and a profile")
        known = {f.name for f in fields(ProfileConfig)}
        settings = sidecar.generator.get("config", {})
        config = ProfileConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings.items() if k in known})
        return cls(
            study=sidecar.study, seed=sidecar.generator.get("seed", 0), config=config,
            profiles={ext: Profile.from_json(p.profile) for ext, p in people.items()},  # type: ignore[arg-type]
            ideals={ext: dict(p.ideal) for ext, p in people.items()},
            participant_ids={ext: p.participant_id for ext, p in people.items() if p.participant_id},
            scene_labels=dict(sidecar.scene_labels),
        )


def profile_labels(profile: Profile) -> dict[str, str | bool]:
    """The profile's categorical factors, the sidecar's labels."""
    return {k: getattr(profile, k) for k in V1_LABELS}


def scene_labels(scene: Scene) -> list[str]:
    """The factors that shape a scene most: the line rule's grouping and direction for abstract
    scenes; handedness for real ones (the relational rules mirror with it), and size order too
    where the generic rows lay out every object."""
    if scene.kind == "abstract":
        return ["grouping", "line_axis"]
    return ["handedness"] if match_roles(scene) else ["handedness", "size_order"]


def save_truth(truth: Truth, path: str | Path) -> None:
    save_sidecar(truth.sidecar(), path)


def load_truth(path: str | Path) -> Truth:
    return Truth.from_sidecar(load_sidecar(path))


def simulate_dataset(
    study_name: str,
    scene_ids: list[str],
    n: int,
    seed: int,
    config: ProfileConfig = ProfileConfig(),
    title: str = "",
    scenes: dict[str, Scene] | None = None,
) -> tuple[Dataset, Truth]:
    """A simulated study of `n` participants ("sim-0001"...), each arranging `scene_ids` in
    order with their own noise, plus its Truth. Deterministic in (seed, config, scenes).
    `scenes` gives scene definitions that take precedence over the catalogue's (e.g. the ones a
    server's study holds); participant ids equal external ids until a server
    assigns its own (see `server.simulate_commands`)."""
    given = dict(scenes or {})
    study_scenes = [given[s] if s in given else get_scene(s) for s in scene_ids]
    # ideals for the whole catalogue, with the study's own definitions of its scenes
    library = {**catalog(), **given, **{s.id: s for s in study_scenes}}
    participants, profiles, ideals = [], {}, {}
    for i in range(n):
        profile_rng, noise_rng = _participant_rngs(seed, i)
        profile = sample_profile(profile_rng, config)
        ext = external_id(i)
        arrangements = [
            Arrangement(
                scene=scene.id,
                scene_version=scene.version,
                state="submitted",
                revision=DRAFTS_PER_SCENE + 1,
                placements=noisy_arrangement(profile, scene, noise_rng),
            )
            for scene in study_scenes
        ]
        participants.append(Participant(id=ext, external_id=ext, state="finished", simulated=True, arrangements=arrangements))
        profiles[ext] = profile
        ideals[ext] = {sid: ideal_arrangement(profile, scene) for sid, scene in sorted(library.items())}
    dataset = Dataset(
        study=StudyInfo(name=study_name, title=title, scenes=list(scene_ids)),
        scenes=study_scenes,
        participants=participants,
    )
    truth = Truth(study=study_name, seed=seed, config=config, profiles=profiles, ideals=ideals,
                  participant_ids={ext: ext for ext in profiles},
                  scene_labels={sid: scene_labels(scene) for sid, scene in sorted(library.items())})
    return dataset, truth
