"""Abstract scenes' rule: one straight line per group (by colour or shape), in size order."""

from __future__ import annotations

import math

from sim_scenes.schema import SHAPES, Scene, SceneObject, hex_to_rgb
from sim_scenes.simulated.footprints import MIN_EDGE_MARGIN, half_extents, size_key
from sim_scenes.simulated.profiles import Profile

# Abstract groups are ordered by this rank (then flipped by the profile's `group_flip`), so a
# person's "which group goes first" is consistent across scenes with different shapes.
SHAPE_RANK = {shape: i for i, shape in enumerate(("box", "cylinder", "cone", "sphere", "capsule", "torus", "other"))}
assert set(SHAPE_RANK) == set(SHAPES)


def _hue(colour: str) -> float:
    r, g, b = hex_to_rgb(colour)
    return math.atan2(math.sqrt(3) * (g - b), 2 * r - g - b) % (2 * math.pi)


def abstract_groups(profile: Profile, scene: Scene) -> list[list[SceneObject]]:
    """The person's groups in order: by their chosen attribute (or the other one if theirs
    does not split this scene), ordered by shape rank or hue, reversed if `group_flip`."""

    def split(attribute: str) -> list[list[SceneObject]]:
        key = (
            (lambda o: (SHAPE_RANK[o.shape], o.shape)) if attribute == "shape" else (lambda o: (_hue(o.colour), o.colour.lower()))
        )
        groups: dict[tuple[float, str], list[SceneObject]] = {}  # (shape rank or hue, name)
        for obj in scene.objects:
            groups.setdefault(key(obj), []).append(obj)
        return [groups[k] for k in sorted(groups)]

    groups = split(profile.grouping)
    if len(groups) == 1:
        groups = split("shape" if profile.grouping == "colour" else "colour")
    return groups[::-1] if profile.group_flip else groups


def lines_layout(profile: Profile, scene: Scene) -> dict[str, tuple[float, float, float]]:
    """Abstract rule: one straight line per group, objects centred on it in size order with
    the person's gap; lines side by side, the whole block centred on the person's offset."""
    along_x = profile.line_axis == "x"
    surface = scene.surface
    room = (surface.width if along_x else surface.depth) - 2 * MIN_EDGE_MARGIN
    lines = []
    for group in abstract_groups(profile, scene):
        ordered = sorted(group, key=size_key, reverse=profile.size_order == "descending")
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
