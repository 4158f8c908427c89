"""The generic rule for objects no rule set knows: rows along the back edge, tall things first,
things of a kind side by side, in the person's size order and handedness."""

from __future__ import annotations

import math

from sim_scenes.schema import SceneObject, Surface
from sim_scenes.simulated.footprints import half_extents, is_round, size_key
from sim_scenes.simulated.profiles import Profile
from sim_scenes.simulated.rules import name_words


TALL = 0.15  # m: objects at least this tall stand behind the shorter ones, which they would hide
HANDLED_WORDS = frozenset({"mug", "cup", "teacup", "jug", "kettle", "teapot", "pan", "saucepan", "pitcher"})


def _kind_word(obj: SceneObject) -> str:
    """What kind of thing an object is, by its name: the last word ("shampoo bottle" -> bottle)."""
    words = obj.name.lower().split()
    return words[-1] if words else obj.id


def _row_yaw(profile: Profile, obj: SceneObject) -> float:
    """Generic rows turn a handled thing's handle (local +x) to the dominant side and lay elongated
    things (toothbrush, comb...) along the row."""
    if name_words(obj) & HANDLED_WORDS:
        return 0.0 if profile.hand_sign > 0 else math.pi
    return math.pi / 2 if not is_round(obj) and obj.size[1] > 1.5 * obj.size[0] else 0.0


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
        members = [sorted(block, key=size_key, reverse=descending) for block in blocks.values()]
        members.sort(key=lambda block: (sum(size_key(o)[0] for o in block), block[0].id), reverse=descending)
        ordered += [o for block in members for o in block]
    return ordered


def rows_layout(profile: Profile, surface: Surface, objects: list[SceneObject]) -> dict[str, tuple[float, float, float]]:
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
