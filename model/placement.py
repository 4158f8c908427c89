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
from collections.abc import Mapping, Sequence

import numpy as np

from model.data import Pose
from sim_scenes.schema import Scene

EPS = 1e-9  # footprints that touch do not overlap
# Footprints may overlap by this much along an axis: the boxes are conservative for turned objects,
# and objects that touch in people's own arrangements overlap by millimetres.
SLACK = 0.01
CHUNK = 256  # answers searched at once
FAR = 1e6  # where padding boxes of no size stand


def half_extents(size: tuple[float, ...], yaw: float) -> tuple[float, float]:
    """Half the x and y extents of the axis-aligned box around a footprint (x, y size at yaw 0)
    turned by yaw."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return (c * size[0] + s * size[1]) / 2, (s * size[0] + c * size[1]) / 2


def nearest_clear(
    points: np.ndarray, half: np.ndarray, bounds: np.ndarray, centres: np.ndarray, halves: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each of A boxes (centres `points`, half extents `half`, both (A, 2)): the centre nearest
    its point at which it lies inside |x| <= bounds[a, 0], |y| <= bounds[a, 1] (bounds (A, 2)) and
    overlaps none of its own M boxes `centres[a]`, `halves[a]` (A, M, 2). Returns the centres
    (A, 2) and whether each has one (A,); one without keeps its point.

    Candidates are every combination of an x and a y from {the point (clamped), the bounds, each
    box's edges grown by the half extents}: K = 2M + 3 values per axis, K^2 centres per box. A
    centre (x_i, y_j) is inside box m when x_i is inside its x range and y_j inside its y range,
    so "inside any box" is one product of the (K, M) range tests: (A, K, M) @ (A, M, K)."""
    if len(points) > CHUNK:  # (bounded memory: the distances are (A, K^2))
        parts = [
            nearest_clear(
                points[i : i + CHUNK], half[i : i + CHUNK], bounds[i : i + CHUNK], centres[i : i + CHUNK], halves[i : i + CHUNK]
            )
            for i in range(0, len(points), CHUNK)
        ]
        return np.concatenate([spots for spots, _ in parts]), np.concatenate([found for _, found in parts])
    room = bounds - half  # (A, 2): how far from the middle a centre may go
    grown = halves + half[:, None]  # (A, M, 2)
    lo, hi = centres - grown, centres + grown  # (A, M, 2): where the centre may not go
    values = np.concatenate(
        [np.minimum(np.maximum(points, -room), room)[:, None], -room[:, None], room[:, None], lo, hi], 1
    )  # (A, K, 2)
    within = (values[:, :, None] > lo[:, None] + EPS) & (values[:, :, None] < hi[:, None] - EPS)  # (A, K, M, 2)
    covered = np.matmul(within[..., 0].astype(np.float32), within[..., 1].astype(np.float32).transpose(0, 2, 1)) > 0  # (A, K, K)
    allowed = np.abs(values) <= room[:, None] + EPS  # (A, K, 2)
    usable = allowed[:, :, None, 0] & allowed[:, None, :, 1] & ~covered
    offset = (values - points[:, None]) ** 2  # (A, K, 2)
    distance = np.where(usable, offset[:, :, None, 0] + offset[:, None, :, 1], np.inf).reshape(len(points), -1)
    best = distance.argmin(1)
    k = values.shape[1]
    rows = np.arange(len(points))
    spots = np.stack([values[rows, best // k, 0], values[rows, best % k, 1]], 1)
    found = np.isfinite(distance[rows, best]) & (room >= -EPS).all(1)
    return np.where(found[:, None], spots, points), found


def overlapping(centres: np.ndarray, halves: np.ndarray, other_centres: np.ndarray, other_halves: np.ndarray) -> np.ndarray:
    """(..., A, B): whether box a and box b overlap by more than touching; centres and halves
    (..., A, 2) and (..., B, 2)."""
    gap = np.abs(centres[..., :, None, :] - other_centres[..., None, :, :]) - (
        halves[..., :, None, :] + other_halves[..., None, :, :]
    )
    return (gap < -EPS).all(-1)


def kept_clear(scene: Scene, answers: Mapping[str, Pose], observed: Mapping[str, Pose]) -> dict[str, Pose]:
    """`answers` (object id -> Pose) each moved the least distance that puts its footprint on the
    surface and clear of the observed objects and of the answers before it in the scene's order
    (a robot puts them down one by one; the order asked does not matter).

    Footprints may overlap by up to SLACK along an axis: a plate that touches the fork and the
    knife stays between them. One that lands on an object goes to the nearest spot off it, however
    far: a robot cannot carry out an answer on top of something. An answer with no clear spot left
    on the surface stays where it was."""
    return kept_clear_many([(scene, answers, observed)])[0]


def kept_clear_many(requests: Sequence[tuple[Scene, Mapping[str, Pose], Mapping[str, Pose]]]) -> list[dict[str, Pose]]:
    """`kept_clear` for several (scene, answers, observed) at once: every answer against its own
    request's observed objects in one search; one by one only within a request, from its first
    answer that lands on an earlier one of it."""
    orders = [_order(scene, answers) for scene, answers, _ in requests]
    rows, boxes, bounds = [], [], []  # per answer and per observed object: (request, x, y, half x, half y)
    for r, ((scene, answers, observed), order) in enumerate(zip(requests, orders)):
        objects = scene.objects_by_id
        rows += [(r, answers[o].x, answers[o].y, *half_extents(objects[o].size, answers[o].yaw)) for o in order]
        boxes += [(r, p.x, p.y, *half_extents(objects[o].size, p.yaw)) for o, p in observed.items() if o in objects]
        bounds.append((scene.surface.width / 2, scene.surface.depth / 2))
    if not rows:
        return [dict(answers) for _, answers, _ in requests]
    table = np.array(rows, dtype=np.float64)
    request, start, half = table[:, 0].astype(int), table[:, 1:3], table[:, 3:]
    seen = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    seen[:, 3:] = np.maximum(seen[:, 3:] - SLACK, 0.0)
    mine = _padded(seen[:, 0].astype(int), seen[:, 1:], len(requests))[0][request]  # (N, M, 4): its request's observed
    limit = np.array(bounds)[request]  # (N, 2)

    xy = start.copy()
    off = overlapping(xy[:, None], half[:, None], mine[:, :, :2], mine[:, :, 2:])[:, 0].any(1) | (
        np.abs(xy) > limit - half + EPS
    ).any(1)
    if off.any():
        xy[off] = nearest_clear(start[off], half[off], limit[off], mine[off, :, :2], mine[off, :, 2:])[0]
    answered = np.concatenate([xy, np.maximum(half - SLACK, 0.0)], 1)  # (N, 4): as obstacles
    # which answers land on an earlier one of their request: each request's answers as slots
    full, slot = _padded(request, np.concatenate([xy, half], 1), len(requests))
    shrunk, _ = _padded(request, answered, len(requests))
    pairs = overlapping(full[..., :2], full[..., 2:], shrunk[..., :2], shrunk[..., 2:])  # (R, A, A): [r, j, i]
    on_earlier = (pairs & np.tri(full.shape[1], k=-1, dtype=bool)).any(-1)[request, slot]
    for j in _redo(request, on_earlier):  # (sequential: each answer is the next one's obstacle)
        before = answered[j - slot[j] : j]
        if not overlapping(xy[j : j + 1], half[j : j + 1], before[:, :2], before[:, 2:]).any():
            continue  # clear of the observed objects' nearest spot and of the earlier answers: the nearest of both
        obstacles = np.concatenate([mine[j], before])[None]
        xy[j] = answered[j, :2] = nearest_clear(
            start[j : j + 1], half[j : j + 1], limit[j : j + 1], obstacles[..., :2], obstacles[..., 2:]
        )[0][0]
    out: list[dict[str, Pose]] = []
    at = 0
    for (_, answers, _), order in zip(requests, orders):
        moved = dict(zip(order, xy[at : at + len(order)].tolist()))
        out.append({o: Pose(moved[o][0], moved[o][1], answers[o].yaw) for o in answers})
        at += len(order)
    return out


def _order(scene: Scene, answers: Mapping[str, Pose]) -> list[str]:
    """The answers' ids in the scene's order: the order they are put down in."""
    return [o.id for o in scene.objects if o.id in answers]


def _padded(group: np.ndarray, boxes: np.ndarray, groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (n, 4), consecutive by `group` (n,), as (groups, most, 4) slots, padded with boxes of
    no size far off every surface (they cover no candidate and overlap nothing); and each box's slot."""
    counts = np.bincount(group, minlength=groups)
    slot = np.arange(len(group)) - (np.cumsum(counts) - counts)[group]
    out = np.zeros((groups, int(counts.max(initial=0)), 4))
    out[:, :, :2] = FAR
    out[group, slot] = boxes
    return out, slot


def _redo(request: np.ndarray, on_earlier: np.ndarray) -> np.ndarray:
    """The answers to place again one by one: in each request, every answer from its first that
    lands on an earlier one."""
    index = np.arange(len(request))
    first = np.full(request.max() + 1, len(request))
    np.minimum.at(first, request, np.where(on_earlier, index, len(request)))
    return np.flatnonzero(index >= first[request])
