"""Plane geometry of the arrangement task, free of viser so it can be unit-tested.

Coordinates follow sim_scenes/schema.py: origin at the centre of the surface top, +x right,
+y away from the participant, +z up, yaw counter-clockwise about +z seen from above.
An object's footprint is the rectangle size[0] x size[1] rotated by its yaw.
"""

from __future__ import annotations

import math

import numpy as np

from model.data import Pose  # one pose type for the model, the prediction service and the 3D app
from model.placement import half_extents  # (the footprint's box, shared with the model's answers)

# Small gap so that a clamped object does not visually overhang the table edge.
EDGE_MARGIN = 0.005


def wrap_angle(angle: float) -> float:
    """Angle in (-pi, pi]."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


def yaw_to_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def wxyz_to_yaw(wxyz: tuple[float, float, float, float] | np.ndarray) -> float:
    """Yaw (rotation about +z) of a quaternion; tilt components are ignored, which is exact for
    the pure z-rotations the yaw-only gizmo produces."""
    w, x, y, z = (float(v) for v in wxyz)
    return wrap_angle(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def translation_limits(
    surface_wh: tuple[float, float], size_xy: tuple[float, float], yaw: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Range of centre positions that keep the whole footprint on the surface."""
    hx, hy = half_extents(size_xy, yaw)
    lim_x = max(surface_wh[0] / 2 - hx - EDGE_MARGIN, 0.0)
    lim_y = max(surface_wh[1] / 2 - hy - EDGE_MARGIN, 0.0)
    return ((-lim_x, lim_x), (-lim_y, lim_y))


def clamp_to_surface(pose: Pose, surface_wh: tuple[float, float], size_xy: tuple[float, float]) -> Pose:
    (x0, x1), (y0, y1) = translation_limits(surface_wh, size_xy, pose.yaw)
    return Pose(min(max(pose.x, x0), x1), min(max(pose.y, y0), y1), wrap_angle(pose.yaw))


def _overlap_matrix(xy: np.ndarray, yaw: np.ndarray, size_xy: np.ndarray, tolerance: float = 1e-3) -> np.ndarray:
    """(N, N) separating-axis test of every pair at once (every drag update runs it): i and j
    overlap unless one of i's or j's two edge axes separates them, i.e. the distance of their
    centres along it is at least the sum of their half-widths along it. Few numpy calls, since
    at N ~ 10 each call's overhead, not the arithmetic, is the cost."""
    n = len(xy)
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.stack([c, s, -s, c], -1).reshape(2 * n, 2)  # rectangle k's edge axes at rows 2k, 2k+1
    dots = np.abs(axes @ axes.T).reshape(n, 2, 2 * n)  # |k's own axis . every axis|
    half_width = (size_xy[:, :, None] * dots).sum(1) / 2  # (N, 2N): k's half-width along every axis
    centre = xy @ axes.T  # (N, 2N): k's centre along every axis
    gap = np.abs(centre[:, None] - centre[None]) - (half_width[:, None] + half_width[None])  # (i, j, axis)
    apart = (gap >= -tolerance).reshape(n, n, n, 2).any(-1)  # (i, j, o): one of o's axes separates i and j
    k = np.arange(n)
    separated = apart[k[:, None], k[None, :], k[:, None]] | apart[k[:, None], k[None, :], k[None, :]]
    overlap = ~separated
    np.fill_diagonal(overlap, False)
    return overlap


def _arrays(poses: list[Pose], sizes: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.array([[p.x, p.y] for p in poses], dtype=float).reshape(-1, 2),
        np.array([p.yaw for p in poses], dtype=float),
        np.array(sizes, dtype=float).reshape(-1, 2),
    )


def footprints_overlap(
    a: Pose, size_a: tuple[float, float], b: Pose, size_b: tuple[float, float], tolerance: float = 1e-3
) -> bool:
    """Separating-axis test of two rotated rectangles; touching (within tolerance) is not overlap."""
    return bool(_overlap_matrix(*_arrays([a, b], [size_a, size_b]), tolerance)[0, 1])


def overlapping_ids(poses: dict[str, Pose], sizes: dict[str, tuple[float, float]]) -> set[str]:
    """Ids of placed objects whose footprint overlaps another placed object's footprint."""
    ids = sorted(poses)
    if len(ids) < 2:
        return set()
    overlap = _overlap_matrix(*_arrays([poses[i] for i in ids], [sizes[i] for i in ids]))
    return {ids[i] for i in np.flatnonzero(overlap.any(axis=1))}


def free_spot(
    surface_wh: tuple[float, float],
    size_xy: tuple[float, float],
    occupied: dict[str, tuple[Pose, tuple[float, float]]],
    step: float = 0.02,
) -> Pose:
    """A pose for a newly placed object: the point of a grid over the surface farthest from all
    placed footprints (near the participant's edge when the table is empty), so that it never
    lands on top of another object if there is room."""
    (x0, x1), (y0, y1) = translation_limits(surface_wh, size_xy, 0.0)
    xs = np.arange(x0, x1 + 1e-9, step) if x1 > x0 else np.array([0.0])
    ys = np.arange(y0, y1 + 1e-9, step) if y1 > y0 else np.array([0.0])
    gx, gy = np.meshgrid(xs, ys)
    points = np.stack([gx.ravel(), gy.ravel()], axis=1)
    if not occupied:
        # Front centre: closest to the participant and easy to see.
        return Pose(0.0, float(y0 + (y1 - y0) * 0.25), 0.0)
    own_radius = 0.5 * math.hypot(*size_xy)
    clearance = np.full(len(points), np.inf)
    for pose, size in occupied.values():
        other_radius = 0.5 * math.hypot(*size)
        distance = np.hypot(points[:, 0] - pose.x, points[:, 1] - pose.y) - other_radius - own_radius
        clearance = np.minimum(clearance, distance)
    # Among points with enough clearance prefer those nearest the participant's edge (low y).
    free = clearance >= 0.01
    if free.any():
        candidates = points[free]
        best = candidates[np.lexsort((np.abs(candidates[:, 0]), candidates[:, 1]))[0]]
    else:
        best = points[int(np.argmax(clearance))]
    return Pose(float(best[0]), float(best[1]), 0.0)


def ray_plane_z(origin: np.ndarray, direction: np.ndarray, z: float) -> np.ndarray | None:
    """Where the ray origin + t * direction (t > 0) meets the horizontal plane at height z."""
    if abs(direction[2]) < 1e-9:
        return None
    t = (z - origin[2]) / direction[2]
    if t <= 0:
        return None
    return origin + t * direction


def project_to_pixels(
    points: np.ndarray, camera_wxyz: np.ndarray, camera_position: np.ndarray, fov: float, width: int, height: int
) -> np.ndarray:
    """World points (N, 3) to pixel coordinates (N, 2) with viser's camera (OpenCV convention:
    +z forward, +x right, +y down; `fov` is vertical, radians). Used by tests and benchmarks to
    aim real mouse events at objects."""
    w, x, y, z = camera_wxyz
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    in_camera = (np.asarray(points, dtype=float) - camera_position) @ rotation
    focal = 0.5 * height / math.tan(fov / 2)
    u = width / 2 + focal * in_camera[:, 0] / in_camera[:, 2]
    v = height / 2 + focal * in_camera[:, 1] / in_camera[:, 2]
    return np.stack([u, v], axis=1)
