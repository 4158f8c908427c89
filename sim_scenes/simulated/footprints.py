"""Footprints and physical plausibility: the box around an object's footprint at a yaw, and
`settle`, which moves an arrangement's objects inside the surface and apart."""

from __future__ import annotations

import math

import numpy as np

from sim_scenes.schema import SceneObject, Surface

# Objects whose footprint is the same at every yaw: no yaw preference, no yaw noise.
ROUND_SHAPES = frozenset({"cylinder", "sphere", "cone", "torus"})
MIN_EDGE_MARGIN = 0.01  # m, nothing is placed closer than this to the surface edge
MIN_CLEARANCE = 0.003  # m, footprints are kept at least this far apart


def is_round(obj: SceneObject) -> bool:
    return obj.shape in ROUND_SHAPES


def half_extents(obj: SceneObject, yaw: float) -> tuple[float, float]:
    """Half extents (x, y) of the axis-aligned box around the object's footprint at `yaw`.
    Round objects use their footprint square at any yaw."""
    if is_round(obj):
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


def size_key(obj: SceneObject) -> tuple[float, str]:
    return (obj.size[0] * obj.size[1] * obj.size[2], obj.id)
