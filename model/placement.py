"""Where an answer can physically go: footprints on the surface and clear of what is already there.

A decoder answers a place for each object; a robot then has to put the object there. An answer that
overlaps an object the robot sees (a toaster on the bowl) cannot be carried out, so NeatNet's
answers are moved the least distance that clears them (NeatNetConfig.keep_clear).

Footprints are the axis-aligned boxes around the rotated rectangles (`half_extents`): conservative
for a turned object, exact at quarter turns, and what makes the nearest clear spot exact and cheap:
the nearest point outside a union of boxes shares each coordinate with the query or with a box edge.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from model.data import Pose
from sim_scenes.schema import Scene

EPS = 1e-9  # footprints that touch do not overlap
# Footprints may overlap by this much along an axis: the boxes are conservative for turned objects,
# and objects that touch in people's own arrangements overlap by millimetres.
SLACK = 0.01


def half_extents(size: tuple[float, ...], yaw: float) -> tuple[float, float]:
    """Half the x and y extents of the axis-aligned box around a footprint (x, y size at yaw 0)
    turned by yaw."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return (c * size[0] + s * size[1]) / 2, (s * size[0] + c * size[1]) / 2


def nearest_clear(
    points: np.ndarray, half: np.ndarray, bounds: np.ndarray, centres: np.ndarray, halves: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each of A boxes (centres `points`, half extents `half`, both (A, 2)): the centre nearest
    its point at which it lies inside |x| <= bounds[0], |y| <= bounds[1] and overlaps none of the
    M boxes `centres`, `halves` (M, 2). Returns the centres (A, 2) and whether each has one (A,);
    one without keeps its point.

    Candidates are every combination of an x and a y from {the point (clamped), the bounds, each
    box's edges grown by the half extents}: (2M + 3)^2 per box, all tested at once."""
    room = bounds - half  # (A, 2): how far from the middle a centre may go
    grown = halves[None] + half[:, None]  # (A, M, 2)
    lo, hi = centres[None] - grown, centres[None] + grown  # (A, M, 2): where the centre may not go
    values = np.concatenate([np.clip(points, -room, room)[:, None], -room[:, None], room[:, None], lo, hi], 1)  # (A, K, 2)
    allowed = np.abs(values) <= room[:, None] + EPS  # (A, K, 2)
    k = values.shape[1]
    candidates = np.stack(np.broadcast_arrays(values[:, :, None, 0], values[:, None, :, 1]), -1).reshape(len(points), k * k, 2)
    usable = (allowed[:, :, None, 0] & allowed[:, None, :, 1]).reshape(len(points), k * k)  # (A, C)
    inside = ((candidates[:, :, None] > lo[:, None] + EPS) & (candidates[:, :, None] < hi[:, None] - EPS)).all(-1)  # (A, C, M)
    usable &= ~inside.any(-1)
    distance = np.where(usable, ((candidates - points[:, None]) ** 2).sum(-1), np.inf)  # (A, C)
    best = distance.argmin(1)
    found = np.isfinite(distance[np.arange(len(points)), best]) & (room >= -EPS).all(1)
    return np.where(found[:, None], candidates[np.arange(len(points)), best], points), found


def overlapping(a_centres: np.ndarray, a_halves: np.ndarray, b_centres: np.ndarray, b_halves: np.ndarray) -> np.ndarray:
    """(A, B): whether box i of a and box j of b overlap by more than touching."""
    gap = np.abs(a_centres[:, None] - b_centres[None]) - (a_halves[:, None] + b_halves[None])
    return (gap < -EPS).all(-1)


def kept_clear(scene: Scene, answers: Mapping[str, Pose], observed: Mapping[str, Pose]) -> dict[str, Pose]:
    """`answers` (object id -> Pose) each moved the least distance that puts its footprint on the
    surface and clear of the observed objects and of the answers before it in the scene's order
    (a robot puts them down one by one; the order asked does not matter).

    Footprints may overlap by up to SLACK along an axis: a plate that touches the fork and the
    knife stays between them. One that lands on an object goes to the nearest spot off it, however
    far: a robot cannot carry out an answer on top of something. An answer with no clear spot left
    on the surface stays where it was."""
    objects = scene.objects_by_id
    order = [o.id for o in scene.objects if o.id in answers]
    if not order:
        return dict(answers)
    bounds = np.array([scene.surface.width / 2, scene.surface.depth / 2])
    seen = [(p.x, p.y, *half_extents(objects[o].size, p.yaw)) for o, p in observed.items() if o in objects]
    boxes = np.array(seen, dtype=np.float64).reshape(-1, 4)  # (M, 4): x, y, half x, half y
    boxes[:, 2:] = np.maximum(boxes[:, 2:] - SLACK, 0.0)
    asked = np.array([(answers[o].x, answers[o].y, *half_extents(objects[o].size, answers[o].yaw)) for o in order])
    start, half = asked[:, :2], asked[:, 2:]
    # all answers against the observed objects at once (most are clear already: the search only for
    # those that are not); one by one only from the first answer that lands on an earlier one
    xy = start.copy()
    off = overlapping(xy, half, boxes[:, :2], boxes[:, 2:]).any(1) | (np.abs(xy) > bounds - half + EPS).any(1)
    if off.any():
        xy[off] = nearest_clear(start[off], half[off], bounds, boxes[:, :2], boxes[:, 2:])[0]
    answered = np.concatenate([xy, np.maximum(half - SLACK, 0.0)], 1)  # (A, 4): as obstacles
    on_earlier = np.flatnonzero(np.triu(overlapping(xy, half, answered[:, :2], answered[:, 2:]).T, 1).any(0))
    for j in range(on_earlier[0] if len(on_earlier) else len(order), len(order)):  # (each answer is the next one's obstacle)
        obstacles = np.concatenate([boxes, answered[:j]])
        spot = nearest_clear(start[j : j + 1], half[j : j + 1], bounds, obstacles[:, :2], obstacles[:, 2:])[0]
        xy[j] = answered[j, :2] = spot[0]
    moved = {o: (float(x), float(y)) for o, (x, y) in zip(order, xy)}
    return {o: Pose(moved[o][0], moved[o][1], answers[o].yaw) for o in answers}
