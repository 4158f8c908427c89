"""The 3D controls of a scene, with real mouse events on a laptop-size window: the first view
shows the whole table, overlapping objects are marked, objects cannot be pushed off the table,
and "Reset view" brings the camera back after looking around."""

from __future__ import annotations

import numpy as np
import pytest
from playwright.sync_api import expect

from server.ui.geometry import half_extents, project_to_pixels
from tests.kit.driver import (
    VIEWPORT,
    camera_settled,
    drag_until,
    join_study,
    mouse_drag,
    place_from_inventory,
    reported_camera,
    saved_on_server,
    scene_canvas_box,
    ui,
    unobstructed,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser


# The side panel has scrolled (to the inventory's last button, `label`), and the scene's task, the
# save status and the Finish button are all inside its visible part.
PANEL_TOP_IN_VIEW_JS = """(label) => {
  const buttons = Array.from(document.querySelectorAll('button'));
  const finish = buttons.find((b) => b.innerText.trim() === 'Finish');
  const last = buttons.find((b) => b.innerText.trim() === label);
  const viewport = finish && finish.closest('.mantine-ScrollArea-viewport');
  if (!viewport || !last || viewport.scrollTop <= 0) return false;
  const box = viewport.getBoundingClientRect();
  const textBox = (text) => {
    const rects = Array.from(viewport.querySelectorAll('p, div')).filter((e) => e.innerText.includes(text))
      .map((e) => e.getBoundingClientRect()).filter((r) => r.height > 0);
    return rects.sort((a, b) => a.height - b.height)[0];  // the innermost element with the text
  };
  const inside = (r) => !!r && r.top >= box.top - 1 && r.bottom <= box.bottom + 1 && r.height > 0;
  const topmost = (r) => { const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
    return !!hit && (finish.contains(hit) || hit.contains(finish)); };
  const finishBox = finish.getBoundingClientRect();
  return inside(finishBox) && topmost(finishBox) && inside(textBox('Scene 1 of 1'))
    && inside(textBox('All changes saved')) && inside(last.getBoundingClientRect());
}"""


def surface_corners_in_pixels(view) -> np.ndarray:
    s, camera = view.editor.scene.surface, reported_camera(view)
    hw, hd = s.width / 2, s.depth / 2
    corners = np.array([[x, y, 0.0] for x in (-hw, hw) for y in (-hd, hd)])
    return project_to_pixels(corners, camera.wxyz, camera.position, camera.fov, camera.image_width, camera.image_height)


def test_framing_overlaps_edges_and_reset_view(stack, page) -> None:
    study = stack.create_study("controls", ["office"])
    participant = join_study(page, stack, study, "P-controls")
    view = wait_for_scene(page, stack, participant, "office")
    camera = reported_camera(view)

    # The whole desk is in view, and large: the canvas is what the side panel leaves free.
    assert camera.image_width <= VIEWPORT["width"] and camera.image_height <= VIEWPORT["height"]
    corners = surface_corners_in_pixels(view)
    assert (corners >= 0).all() and (corners[:, 0] <= camera.image_width).all()
    assert (corners[:, 1] <= camera.image_height).all()
    assert np.ptp(corners[:, 0]) > 0.6 * camera.image_width, "the desk should fill most of the view"

    # Two objects pushed onto each other are marked, in the 3D view and in the panel.
    place_from_inventory(page, view, "notepad")
    # With an object selected (its controls shown) above the rest of the desk's 11 objects, the
    # panel scrolls; the task, the save status and Finish stay in view.
    last = view.editor.scene.objects[-1].label
    expect(ui(page).get_by_role("button", name="Deselect")).to_be_visible()
    ui(page).get_by_role("button", name=last, exact=True).scroll_into_view_if_needed()
    frame = page.main_frame.child_frames[0]
    wait_until(lambda: frame.evaluate(PANEL_TOP_IN_VIEW_JS, last), what="the panel scrolled, its top in view")
    place_from_inventory(page, view, "books")
    poses = view.editor.layout.poses
    drag_until(
        page,
        view,
        lambda: unobstructed(view, ["books"]),
        lambda: (poses["notepad"].x - poses["books"].x, poses["notepad"].y - poses["books"].y),
        lambda: view.editor.layout.overlapping() == {"notepad", "books"},
        what="books dragged onto the notepad",
    )
    notepad = poses["notepad"]
    expect(ui(page).get_by_text("Overlapping:")).to_be_visible()
    assert view.editor.nodes["books"].overlap.visible and view.editor.nodes["notepad"].overlap.visible
    assert not view.editor.nodes["books"].selection.visible or view.editor.selected == "books"

    # Dragging far past the back edge stops at the edge: the footprint stays on the desk.
    past_back_edge = view.editor.scene.surface.depth / 2 + 0.3  # still on the canvas, above the desk
    drag_until(
        page,
        view,
        lambda: "books",
        lambda: (0.0, past_back_edge - poses["books"].y),
        lambda: poses["books"].y > notepad.y + 0.2,
        what="books dragged towards the edge",
    )
    pose = view.editor.layout.poses["books"]
    hx, hy = half_extents(view.editor.scene.object("books").size[:2], pose.yaw)
    assert pose.y + hy <= view.editor.scene.surface.depth / 2 + 1e-6
    assert abs(pose.x) + hx <= view.editor.scene.surface.width / 2 + 1e-6
    wait_until(lambda: not view.editor.layout.overlapping(), what="the overlap mark cleared")
    expect(ui(page).get_by_text("Overlapping:")).to_be_hidden()
    wait_until(lambda: saved_on_server(view), what="the clamped pose stored")

    # Looking around (drag on the empty background), then "Reset view" frames the desk again.
    canvas = scene_canvas_box(page)
    # Top right of the canvas: empty floor, away from the desk and viser's notices (top left).
    start = np.array([canvas["x"] + 0.85 * canvas["width"], canvas["y"] + 0.15 * canvas["height"]])
    mouse_drag(page, start, start - np.array([220.0, -60.0]))
    wait_until(lambda: not camera_settled(view), what="the camera to orbit")
    ui(page).get_by_role("button", name="Reset view").click()
    wait_until(lambda: camera_settled(view), what="the camera back at the framing view")
