"""Geometry checks for arrangements, written independently of the generator's own code."""

from __future__ import annotations

import math

from sim_scenes.schema import Scene, SceneObject


def footprint_corners(obj: SceneObject, x: float, y: float, yaw: float) -> list[tuple[float, float]]:
    """The exact (rotated) footprint rectangle, computed independently of the generator."""
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = obj.size[0] / 2, obj.size[1] / 2
    return [(x + c * a - s * b, y + s * a + c * b) for a, b in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]


def polygons_overlap(p: list[tuple[float, float]], q: list[tuple[float, float]]) -> bool:
    """Separating-axis test for two convex polygons (touching counts as not overlapping)."""
    for poly in (p, q):
        for i in range(len(poly)):
            (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % len(poly)]
            nx, ny = y2 - y1, x1 - x2
            pa = [nx * x + ny * y for x, y in p]
            qa = [nx * x + ny * y for x, y in q]
            if max(pa) <= min(qa) + 1e-12 or max(qa) <= min(pa) + 1e-12:
                return False
    return True


def plausibility_problems(scene: Scene, placements) -> list[str]:
    """Every object placed once, footprints inside the surface and pairwise disjoint."""
    problems = []
    if sorted(p.object for p in placements) != sorted(scene.object_ids):
        problems.append("not every object placed exactly once")
    half_w, half_d = scene.surface.width / 2, scene.surface.depth / 2
    corners = {}
    for pl in placements:
        obj = scene.object(pl.object)
        corners[pl.object] = footprint_corners(obj, pl.x, pl.y, pl.yaw)
        if not pl.placed or not all(abs(cx) <= half_w + 1e-9 and abs(cy) <= half_d + 1e-9 for cx, cy in corners[pl.object]):
            problems.append(f"{pl.object} not inside the surface")
    ids = list(corners)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            if polygons_overlap(corners[a], corners[b]):
                problems.append(f"{a} overlaps {b}")
    return problems
