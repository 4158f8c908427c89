"""model.placement: answers moved the least distance that keeps them on the surface and clear."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model.data import Pose
from model.placement import CHUNK, SLACK, half_extents, kept_clear, kept_clear_many, nearest_clear
from model.methods.base import target_from_names
from sim_scenes.schema import Surface

BOUNDS = np.array([0.6, 0.4])


def clear(point, half, centres, halves) -> np.ndarray | None:
    """nearest_clear for one box: its spot, or None."""
    boxes = np.array(centres, float).reshape(1, -1, 2), np.array(halves, float).reshape(1, -1, 2)
    spots, found = nearest_clear(np.array([point], float), np.array([half], float), BOUNDS[None], *boxes)
    return spots[0] if found[0] else None


def overlaps(a: tuple, b: tuple, slack: float = 0.0) -> bool:
    """Boxes (x, y, hx, hy) overlap by more than touching (by more than `slack` along each axis)."""
    return abs(a[0] - b[0]) < a[2] + b[2] - slack - 1e-7 and abs(a[1] - b[1]) < a[3] + b[3] - slack - 1e-7


def test_a_clear_answer_stays_and_one_inside_a_box_leaves_by_the_nearest_edge() -> None:
    assert clear((0.3, 0.1), (0.05, 0.05), [(0.0, 0.0)], [(0.1, 0.1)]) == pytest.approx((0.3, 0.1))
    # 0.02 inside the right edge of the grown box (0.1 + 0.05): out to the right, y kept
    assert clear((0.13, 0.03), (0.05, 0.05), [(0.0, 0.0)], [(0.1, 0.1)]) == pytest.approx((0.15, 0.03))


def test_the_nearest_spot_may_be_a_corner_where_two_boxes_meet() -> None:
    """Two boxes side by side: a point over their seam near the top leaves upwards, not sideways
    into the other box; a point in the notch of an L leaves at the notch's corner."""
    centres, halves = [(-0.1, 0.0), (0.1, 0.0)], [(0.1, 0.1), (0.1, 0.1)]
    assert clear((0.0, 0.12), (0.02, 0.02), centres, halves) == pytest.approx((0.0, 0.12))
    assert clear((0.0, 0.09), (0.02, 0.02), centres, halves) == pytest.approx((0.0, 0.12))
    # an L: a tall box on the left, a low one on the right; the notch's corner is (0.02 + 0.02, 0.02 + 0.02)
    corner = clear((0.03, 0.03), (0.02, 0.02), [(-0.1, 0.1), (0.1, -0.1)], [(0.12, 0.2), (0.2, 0.12)])
    assert corner == pytest.approx((0.04, 0.04))


def test_the_surface_edge_bounds_the_answer_and_a_full_surface_has_no_spot() -> None:
    assert clear((0.7, 0.0), (0.05, 0.05), [], []) == pytest.approx((0.55, 0.0))
    assert clear((0.0, 0.0), (0.05, 0.05), [(0.0, 0.0)], [(0.6, 0.4)]) is None
    assert clear((0.0, 0.0), (0.7, 0.05), [], []) is None  # wider than the surface at this yaw


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.3, 0.3), st.floats(0.01, 0.15), st.floats(0.01, 0.15)), max_size=8),
    st.tuples(st.floats(-0.6, 0.6), st.floats(-0.4, 0.4)),
    st.tuples(st.floats(0.01, 0.1), st.floats(0.01, 0.1)),
)
def test_the_spot_is_clear_and_no_grid_point_that_is_clear_is_nearer(boxes, point, half) -> None:
    spot = clear(point, half, [b[:2] for b in boxes], [b[2:] for b in boxes])
    xs, ys = np.meshgrid(np.linspace(-0.6 + half[0], 0.6 - half[0], 121), np.linspace(-0.4 + half[1], 0.4 - half[1], 81))
    grid = [(x, y) for x, y in zip(xs.ravel(), ys.ravel()) if not any(overlaps((x, y, *half), b) for b in boxes)]
    if spot is None:
        assert not grid
        return
    assert not any(overlaps((*spot, *half), b) for b in boxes)
    assert np.all(np.abs(spot) <= BOUNDS - np.array(half) + 1e-9)
    if grid:
        nearest = min(np.hypot(x - point[0], y - point[1]) for x, y in grid)
        assert np.hypot(*(spot - point)) <= nearest + 1e-9


def counter(*objects: tuple[str, tuple[float, float, float]]):
    names, sizes = zip(*objects)
    return target_from_names(list(names), list(sizes), Surface(width=1.0, depth=0.6)).scene


def test_answers_keep_clear_of_what_is_observed_and_of_each_other() -> None:
    """A mug answered 3 cm into the observed plate moves just off it (SLACK of overlap allowed);
    a cup answered on the mug's new place moves off the mug; neither is turned."""
    scene = counter(("plate", (0.26, 0.26, 0.02)), ("mug", (0.1, 0.1, 0.1)), ("cup", (0.1, 0.1, 0.1)))
    answers = kept_clear(scene, {"cup": Pose(0.17, 0.04), "mug": Pose(0.15, 0.0, math.pi / 2)}, {"plate": Pose(0.0, 0.0)})
    assert list(answers) == ["cup", "mug"]  # in the order asked; placed in the scene's (the mug first)
    assert (answers["mug"].x, answers["mug"].y, answers["mug"].yaw) == pytest.approx((0.13 + 0.05 - SLACK, 0.0, math.pi / 2))
    boxes = [(0.0, 0.0, 0.13, 0.13)] + [(p.x, p.y, *half_extents((0.1, 0.1), p.yaw)) for p in answers.values()]
    assert not any(overlaps(a, b, SLACK) for i, a in enumerate(boxes) for b in boxes[i + 1 :]), answers
    assert answers["cup"].distance(Pose(0.17, 0.04)) == pytest.approx(0.1 - SLACK - 0.04)  # up, off the mug


def test_an_answer_touching_its_neighbours_stays_and_one_on_top_leaves_however_far() -> None:
    """A plate whose edges overlap the fork's and the knife's by 4 mm stays between them; a mug
    answered on the middle of a box goes to the nearest spot off it, beside the box."""
    scene = counter(("fork", (0.02, 0.18, 0.01)), ("knife", (0.02, 0.2, 0.01)), ("plate", (0.26, 0.26, 0.02)))
    seen = {"fork": Pose(-0.136, 0.0), "knife": Pose(0.136, 0.0)}
    assert kept_clear(scene, {"plate": Pose(0.0, 0.0)}, seen)["plate"] == Pose(0.0, 0.0)
    scene = counter(("box", (0.6, 0.3, 0.3)), ("mug", (0.1, 0.1, 0.1)))
    mug = kept_clear(scene, {"mug": Pose(0.05, 0.02)}, {"box": Pose(0.0, 0.0)})["mug"]
    assert (mug.x, mug.y) == pytest.approx((0.05, 0.15 + 0.05 - SLACK))


def test_requests_kept_clear_together_are_answered_as_one_at_a_time() -> None:
    """Tables of two sizes, 0 to 6 observed objects, 5 answers each, many landing on each other."""
    tables = [
        counter(*[(f"thing {i}", (0.05 + 0.02 * i, 0.08, 0.1)) for i in range(11)]),
        target_from_names([f"item {i}" for i in range(11)], [(0.12, 0.1, 0.1)] * 11, Surface(width=0.6, depth=0.4)).scene,
    ]
    rng = np.random.default_rng(0)
    requests = []
    for r in range(30):
        scene = tables[r % 2]
        ids = [o.id for o in scene.objects]
        m = int(rng.integers(0, 7))
        observed = {o: Pose(*rng.uniform(-0.25, 0.25, 2), rng.uniform(-3, 3)) for o in ids[:m]}
        requests.append((scene, {o: Pose(*rng.uniform(-0.2, 0.2, 2), rng.uniform(-3, 3)) for o in ids[m : m + 5]}, observed))
    together = kept_clear_many(requests)
    assert together == [kept_clear(*request) for request in requests]
    assert sum(a != requests[i][1] for i, a in enumerate(together)) > 20  # most requests had answers to move


def test_many_boxes_are_searched_in_chunks_with_the_same_answers() -> None:
    rng = np.random.default_rng(1)
    n = 2 * CHUNK + 7
    points, half = rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.01, 0.1, (n, 2))
    centres, halves = rng.uniform(-0.5, 0.5, (n, 4, 2)), rng.uniform(0.01, 0.1, (n, 4, 2))
    bounds = np.tile(BOUNDS, (n, 1))
    spots, found = nearest_clear(points, half, bounds, centres, halves)
    alone = [
        nearest_clear(points[i : i + 1], half[i : i + 1], bounds[i : i + 1], centres[i : i + 1], halves[i : i + 1])
        for i in range(n)
    ]
    np.testing.assert_array_equal(spots, np.concatenate([s for s, _ in alone]))
    np.testing.assert_array_equal(found, np.concatenate([f for _, f in alone]))
    assert (spots != points).any(1).sum() > n // 4  # many had to move
