"""The participant view's plane geometry and look, without a browser."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.ui.geometry import (
    Pose,
    clamp_to_surface,
    footprints_overlap,
    free_spot,
    overlapping_ids,
    project_to_pixels,
    ray_plane_z,
    wxyz_to_yaw,
    yaw_to_wxyz,
)
from server.ui.look import contact_shadow, footprint_marker, framing_camera, surface_word, wall_tiles
from sim_scenes.catalog import get_scene

SURFACE = (1.2, 0.8)


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi])
def test_yaw_round_trips_through_quaternions(yaw: float) -> None:
    assert math.isclose(math.cos(wxyz_to_yaw(yaw_to_wxyz(yaw)) - yaw), 1.0, abs_tol=1e-12)


def test_clamp_keeps_the_rotated_footprint_on_the_surface() -> None:
    pose = clamp_to_surface(Pose(5.0, -5.0, math.pi / 2), SURFACE, (0.4, 0.1))
    # Turned by 90 degrees the 0.4 m side runs along y: half extents 0.05 (x) and 0.2 (y).
    assert pose.x == pytest.approx(0.6 - 0.05 - 0.005) and pose.y == pytest.approx(-0.4 + 0.2 + 0.005)
    inside = Pose(0.1, 0.1, 0.0)
    assert clamp_to_surface(inside, SURFACE, (0.1, 0.1)) == inside


def test_overlap_is_a_rotated_rectangle_test_and_touching_is_not_overlap() -> None:
    size = (0.2, 0.2)
    assert footprints_overlap(Pose(0, 0, 0), size, Pose(0.15, 0, 0), size)
    assert not footprints_overlap(Pose(0, 0, 0), size, Pose(0.2, 0, 0), size)  # edges touch
    # Axis-aligned boxes would overlap here; turned 45 degrees they only meet at the corners' gap.
    assert not footprints_overlap(Pose(0, 0, math.pi / 4), size, Pose(0.25, 0.25, math.pi / 4), size)
    poses = {"a": Pose(0, 0, 0), "b": Pose(0.1, 0, 0), "c": Pose(0.5, 0.3, 0)}
    assert overlapping_ids(poses, dict.fromkeys(poses, size)) == {"a", "b"}


def corners(pose: Pose, size: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * np.array(size) / 2
    return local @ np.array([[c, s], [-s, c]]) + (pose.x, pose.y)


def separated_by_corners(a: np.ndarray, b: np.ndarray, tolerance: float = 1e-3) -> bool:
    """The textbook separating-axis test on corner lists, one pair at a time."""
    for rectangle in (a, b):
        for edge in (rectangle[1] - rectangle[0], rectangle[2] - rectangle[1]):
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() + tolerance or pb.max() <= pa.min() + tolerance:
                return True
    return False


def test_all_pairs_overlap_test_agrees_with_the_pairwise_corner_test() -> None:
    rng = np.random.default_rng(7)
    for _ in range(40):
        ids = [f"o{i}" for i in range(9)]
        poses = {i: Pose(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi)) for i in ids}
        sizes = {i: tuple(rng.uniform(0.04, 0.25, 2)) for i in ids}
        expected = {
            i
            for i in ids
            for j in ids
            if i != j and not separated_by_corners(corners(poses[i], sizes[i]), corners(poses[j], sizes[j]))
        }
        assert overlapping_ids(poses, sizes) == expected


def test_free_spot_avoids_placed_objects_while_there_is_room() -> None:
    occupied: dict = {}
    for i in range(6):
        pose = free_spot(SURFACE, (0.15, 0.15), occupied)
        assert not any(footprints_overlap(pose, (0.15, 0.15), p, s) for p, s in occupied.values())
        assert clamp_to_surface(pose, SURFACE, (0.15, 0.15)) == pose
        occupied[str(i)] = (pose, (0.15, 0.15))


def test_projection_and_ray_agree() -> None:
    """A pixel projected from a point and the ray back through it meet at the same point."""
    scene = get_scene("dining")
    position, look_at, fov = framing_camera(scene, 1366 / 768)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, (0, 0, 1.0))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    matrix = np.stack([right, down, forward], axis=1)  # camera axes (OpenCV) as columns
    w = math.sqrt(max(0.0, 1 + np.trace(matrix))) / 2
    wxyz = np.array(
        [
            w,
            (matrix[2, 1] - matrix[1, 2]) / (4 * w),
            (matrix[0, 2] - matrix[2, 0]) / (4 * w),
            (matrix[1, 0] - matrix[0, 1]) / (4 * w),
        ]
    )
    point = np.array([0.2, -0.1, 0.0])
    ((u, v),) = project_to_pixels(point[None], wxyz, position, fov, 1366, 768)
    focal = 0.5 * 768 / math.tan(fov / 2)
    direction = matrix @ np.array([(u - 683) / focal, (v - 384) / focal, 1.0])
    assert np.allclose(ray_plane_z(position, direction, 0.0), point, atol=1e-9)
    assert ray_plane_z(position, -direction, 0.0) is None  # behind the camera


@pytest.mark.parametrize("scene_id", ["abstract_1", "abstract_2", "dining", "office", "bathroom_shelf"])
@pytest.mark.parametrize("aspect", [1032 / 768, 1110 / 900, 0.8])
def test_framing_shows_the_whole_surface(scene_id: str, aspect: float) -> None:
    scene = get_scene(scene_id)
    position, look_at, fov = framing_camera(scene, aspect)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, (0, 0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    hw, hd = scene.surface.width / 2, scene.surface.depth / 2
    corners = np.array([[x, y, 0.0] for x in (-hw, hw) for y in (-hd, hd)]) - position
    depth = corners @ forward
    horizontal = np.abs(corners @ right) / depth / (math.tan(fov / 2) * aspect)
    vertical = np.abs(corners @ up) / depth / math.tan(fov / 2)
    assert (depth > 0).all() and horizontal.max() <= 1.0 and vertical.max() <= 1.0
    assert max(horizontal.max(), vertical.max()) > 0.7, "framed, but too far away"


def test_surface_words_and_images() -> None:
    assert [surface_word(get_scene(s)) for s in ("dining", "office", "bathroom_shelf")] == ["table", "desk", "shelf"]
    shadow = contact_shadow(0.3)
    assert shadow.shape[2] == 4 and shadow[..., 3].max() <= round(0.3 * 255) and shadow[0, 0, 3] == 0
    marker = footprint_marker((255, 0, 0), 0.0)
    assert marker[marker.shape[0] // 2, marker.shape[1] // 2, 3] == 0  # hollow outline
    wall = wall_tiles(2.4, 1.2, 1.0)
    assert wall.shape[:2] == (int(2.4 * 256),) * 2 and wall.dtype == np.uint8
    column = wall[:, wall.shape[1] // 2 + 3].astype(int).sum(axis=1)
    shelf_row = int(1.2 * 256)
    assert column[shelf_row - 10] < column[shelf_row + 10], "the shadow is just below the shelf"
