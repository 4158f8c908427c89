"""The 3D app on a phone and a tablet held upright and the phone held sideways (touch, Chromium's
mobile emulation) next to a laptop: how much of the screen shows the 3D scene once it is
interactive, every placed object in that part, drops by touch where the finger meets the table,
the panel's top in view while its list scrolls, and a whole study done by touch only.

The uncovered shares are in docs/benchmarks.md ("The 3D view on small screens"):
`.venv/bin/python -m pytest -q -s tests/browser/test_small_screens.py -k uncovered` prints them.
"""

from __future__ import annotations

import numpy as np
import pytest
from playwright.sync_api import expect

from server.ui.geometry import translation_limits
from tests.kit.driver import (
    DEVICES,
    camera_settled,
    drag_outcome,
    join_study,
    object_corners_in_pixels,
    place_from_inventory,
    reported_camera,
    scene_canvas_box,
    saved_on_server,
    to_pixels,
    touch_drag,
    touch_gesture,
    ui,
    unobstructed,
    view_boxes,
    wait_for_scene,
    wait_until,
)
from tests.browser.test_scene_controls import PANEL_TOP_IN_VIEW_JS

pytestmark = pytest.mark.browser

# The least share of the screen that shows the 3D scene, the panel open.
UNCOVERED_GOAL = {"phone": 0.70, "tablet": 0.70, "phone-sideways": 0.70, "laptop": 0.70}
TOUCH_DROP_TOLERANCE = 0.02  # metres between where the finger lifts and where the object lands


@pytest.mark.parametrize("device", list(DEVICES))
def test_uncovered_share_and_every_placed_object_in_view(stack, new_page, device: str) -> None:
    page = new_page(**DEVICES[device])
    study = stack.create_study(f"uncovered-{device}", ["abstract_1"])
    participant = join_study(page, stack, study, f"P-uncovered-{device}")
    view = wait_for_scene(page, stack, participant, "abstract_1")
    boxes = view_boxes(page)
    share = boxes.uncovered_share
    print(
        f"\nuncovered share {device} {boxes.frame[2]:.0f}x{boxes.frame[3]:.0f}: {share:.1%} "
        f"(canvas {boxes.canvas}, panel {boxes.panel})"
    )
    assert share >= UNCOVERED_GOAL[device], f"{device}: only {share:.1%} of the screen shows the 3D scene"
    # The first scene was framed before the browser reported its docked canvas, for the shape the
    # window's size gives it (server/ui/chrome.py docked_canvas): that shape is the canvas's.
    assert view.docked_aspect == pytest.approx(boxes.canvas[2] / boxes.canvas[3], abs=0.01)

    for object_id in view.editor.scene.object_ids:
        place_from_inventory(page, view, object_id)
    # Placing changes the panel's list, never the view: the camera is still the framing one.
    wait_until(lambda: camera_settled(view), what="the camera at the framing view")
    boxes = view_boxes(page)
    hidden = [
        object_id
        for object_id in view.editor.scene.object_ids
        if not all(boxes.uncovered(corner) for corner in object_corners_in_pixels(page, view, object_id))
    ]
    assert not hidden, f"{device}: {hidden} not wholly in the uncovered part of the 3D view"


@pytest.mark.parametrize("device", ["phone", "tablet", "phone-sideways"])
def test_panel_top_stays_in_view_while_the_list_scrolls(stack, new_page, device: str) -> None:
    page = new_page(**DEVICES[device])
    study = stack.create_study(f"pinned-{device}", ["office"])
    participant = join_study(page, stack, study, f"P-pinned-{device}")
    view = wait_for_scene(page, stack, participant, "office")
    place_from_inventory(page, view, "notepad")
    expect(ui(page).get_by_role("button", name="Deselect")).to_be_visible()
    last = view.editor.scene.objects[-1].label
    ui(page).get_by_role("button", name=last, exact=True).scroll_into_view_if_needed()
    frame = page.main_frame.child_frames[0]
    wait_until(lambda: frame.evaluate(PANEL_TOP_IN_VIEW_JS, last), what="the panel scrolled, its top in view")


def finger_drop(page, view, object_id: str, target: tuple[float, float], aim) -> None:
    """Grab the object by touch and lift the finger where its grabbed point belongs when its
    centre is at `target`; grabs the page takes as a camera turn are aimed and tried again."""
    size = view.editor.scene.object(object_id).size
    for _attempt in range(3):
        pose, seen = view.editor.layout.poses[object_id], reported_camera(view)
        # The near-left part: the centre is under the selected object's gizmo.
        offset = np.array([-0.25 * size[0], -0.25 * size[1], 0.0])
        grab = np.array([pose.x, pose.y, size[2] * 0.6]) + offset
        start, end = to_pixels(page, view, np.array([grab, [target[0] + offset[0], target[1] + offset[1], grab[2]]]))
        touch_drag(page, start, end)
        if drag_outcome(view, object_id, pose, seen) == "moved":
            wait_until(lambda: view.editor.nodes[object_id].grab_offset is None, what="the drag to end")
            return
        aim()
    raise AssertionError(f"every touch grab of {object_id} turned the camera")


@pytest.mark.parametrize("device", ["phone", "tablet", "phone-sideways"])
def test_touch_drops_land_where_the_finger_meets_the_table(stack, new_page, device: str) -> None:
    page = new_page(**DEVICES[device])
    study = stack.create_study(f"touch-drops-{device}", ["dining"])
    participant = join_study(page, stack, study, f"P-touch-drops-{device}")
    view = wait_for_scene(page, stack, participant, "dining")
    place_from_inventory(page, view, "plate")

    def aim() -> None:
        view.editor.reset_view()
        wait_until(lambda: camera_settled(view), what="the browser at the framing camera")

    aim()
    size = view.editor.scene.object("plate").size
    (x0, x1), (y0, y1) = translation_limits((view.editor.scene.surface.width, view.editor.scene.surface.depth), size[:2], 0.0)
    targets = {
        "front left": (0.5 * x0, 0.5 * y0),
        "front right": (0.5 * x1, 0.5 * y0),
        "back left": (0.5 * x0, 0.5 * y1),
        "back right": (0.5 * x1, 0.5 * y1),
        "far edge": (0.0, y1 - 0.01),
    }
    for name, target in targets.items():
        finger_drop(page, view, "plate", target, aim)
        stored = view.editor.layout.poses["plate"]
        error = float(np.hypot(stored.x - target[0], stored.y - target[1]))
        assert error < TOUCH_DROP_TOLERANCE, f"{device}, {name}: dropped {error * 100:.1f} cm from the finger"
    wait_until(lambda: saved_on_server(view), what="the last drop stored")


def test_a_whole_study_by_touch_only(stack, new_page) -> None:
    page = new_page(**DEVICES["phone"])
    study = stack.create_study("touch-only", ["abstract_2", "bathroom_shelf"], completion_code="TOUCH-OK")
    participant = join_study(page, stack, study, "P-touch-only")
    for scene_id, advance in [("abstract_2", "Next scene"), ("bathroom_shelf", "Finish")]:
        view = wait_for_scene(page, stack, participant, scene_id)
        for object_id in view.editor.scene.object_ids:
            ui(page).get_by_role("button", name=view.editor.scene.object(object_id).label, exact=True).tap()
            wait_until(lambda object_id=object_id: object_id in view.editor.layout.poses, what=f"{object_id} placed")
        # Nothing selected (no gizmo over the surface), then an object no other one hides.
        ui(page).get_by_role("button", name="Deselect").tap()
        wait_until(lambda view=view: view.editor.selected is None, what="nothing selected")
        moved = unobstructed(view, view.editor.scene.object_ids)
        before = view.editor.layout.poses[moved]
        target = (0.0, 0.0)

        def aim(view=view) -> None:
            ui(page).get_by_role("button", name="Reset view").tap()
            wait_until(lambda: camera_settled(view), what="the camera back at the framing view")

        finger_drop(page, view, moved, target, aim)
        assert view.editor.layout.poses[moved] != before
        wait_until(lambda view=view: saved_on_server(view), what=f"{scene_id} stored")
        ui(page).get_by_role("button", name=advance).tap()
    expect(ui(page).get_by_text("TOUCH-OK")).to_be_visible()
    (row,) = [p for p in stack.participants(study) if p["participant_id"] == participant]
    assert row["state"] == "finished"


def test_touch_turns_zooms_and_resets_the_view(stack, new_page) -> None:
    page = new_page(**DEVICES["phone"])
    study = stack.create_study("touch-camera", ["dining"])
    participant = join_study(page, stack, study, "P-touch-camera")
    view = wait_for_scene(page, stack, participant, "dining")
    canvas = scene_canvas_box(page)
    centre = np.array([canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 2])

    def distance() -> float:
        camera = reported_camera(view)
        return float(np.linalg.norm(camera.position - camera.look_at))

    # Two fingers moving apart on the floor above the table: the view comes closer.
    framed = distance()
    above = centre - np.array([0.0, 0.3 * canvas["height"]])
    spread = np.array([0.1 * canvas["width"], 0.0])
    touch_gesture(page, [(above - spread, above - 3 * spread), (above + spread, above + 3 * spread)])
    wait_until(lambda: distance() < 0.9 * framed, what=lambda: f"a pinch to zoom in ({distance():.2f} m, framed {framed:.2f} m)")
    ui(page).get_by_role("button", name="Reset view").tap()
    wait_until(lambda: camera_settled(view), what="the camera back at the framing view")
    # One finger dragged across the floor turns the view around the table.
    before = reported_camera(view)
    touch_drag(page, above - 2 * spread, above + 2 * spread)
    wait_until(lambda: not np.allclose(reported_camera(view).wxyz, before.wxyz, atol=1e-3), what="the view turned")
    assert abs(distance() - framed) < 0.05 * framed, "a one-finger drag turns the view, it does not zoom"
