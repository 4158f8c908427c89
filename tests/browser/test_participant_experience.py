"""What a participant sees and can do: a branded loading screen and never viser's developer
screens, drops where the pointer is, a whole scene placed by keyboard, and an old tab that says
it is inactive."""

from __future__ import annotations

from urllib.parse import unquote

import numpy as np
import pytest
from playwright.sync_api import expect

from server.ui import chrome
from server.ui.geometry import translation_limits
from tests.kit.driver import (
    camera_reported_at,
    camera_settled,
    drag_outcome,
    join_study,
    mouse_drag,
    place_from_inventory,
    reported_camera,
    saved_on_server,
    to_pixels,
    ui,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser

# Visible pieces of viser's own screens: connection panel (URL field, "Dev Settings", "Save
# Canvas", the scene tree), the settings toggle, and notifications such as the software-WebGL one.
DEVELOPER_UI_JS = """() => {
  const shown = (el) => !!el && el.getClientRects().length > 0 && getComputedStyle(el).visibility !== 'hidden';
  const found = [];
  for (const el of document.querySelectorAll('.mantine-Notification-root, .tabler-icon-adjustments, input'))
    if (shown(el)) found.push(el.className.baseVal || el.className || el.tagName);
  for (const text of ['Dev Settings', 'Save Canvas', 'WorldAxes', 'Software WebGL', 'ws://'])
    if (document.body.innerText.includes(text)) found.push(text);
  return found;
}"""


def frame(page):
    return wait_until(
        lambda: page.main_frame.child_frames[0] if page.main_frame.child_frames else None, what="the 3D app's frame"
    )


def loading_shown(page) -> bool:
    return page.locator("#loading").is_visible()


def test_loading_screen_until_interactive_and_never_a_developer_screen(stack, page) -> None:
    study = stack.create_study("no-dev-ui", ["abstract_1"], completion_code="NO-DEV")
    tickets: list[str] = []
    page.on("framenavigated", lambda f: tickets.append(f.url) if "handoff" in f.url else None)
    participant = join_study(page, stack, study, "P-nodev")
    assert "#" not in page.url and "handoff" not in page.url and "websocket" not in page.url
    # From Start until the scene is interactive: either the loading screen covers everything, or
    # none of viser's own screens is visible.
    seen_loading = False
    while True:
        covered = loading_shown(page)
        seen_loading = seen_loading or covered
        if not covered:
            break
        assert "Preparing your scene" in page.locator("#loading").inner_text()
    view = wait_for_scene(page, stack, participant, "abstract_1")
    app = frame(page)
    assert seen_loading
    # This Chromium renders WebGL in software (SwiftShader): the frame page opened the 3D app at
    # the reduced pixel ratio for software rendering (static/simulator.js).
    canvas_ratio = app.evaluate("""() => {
      const c = Array.from(document.querySelectorAll('canvas')).sort((a, b) => b.width - a.width)[0];
      return c.width / c.clientWidth; }""")
    assert canvas_ratio == pytest.approx(0.5, abs=0.01)
    assert app.evaluate(DEVELOPER_UI_JS) == []
    ticket = ticket_in(tickets[0]) if tickets else "handoff"
    visible = page.locator("body").inner_text() + app.locator("body").inner_text()
    assert ticket not in visible and "handoff" not in visible

    for object_id in view.editor.scene.object_ids:
        view.editor.place(object_id)
    ui(page).get_by_role("button", name="Finish").click()
    expect(ui(page).get_by_text("NO-DEV")).to_be_visible()
    assert app.evaluate(DEVELOPER_UI_JS) == []


def ticket_in(url: str) -> str:
    """The one-time ticket of a URL that carries the 3D app's link ("handoff=<study>.<ticket>"),
    however many times it is percent-encoded (the frame page's fragment, the 3D app's own URL)."""
    while unquote(url) != url:
        url = unquote(url)
    return url.split("handoff=")[-1].split("&")[0].split(".")[-1]


def focused_label(page) -> str:
    return frame(page).evaluate("() => (document.activeElement && document.activeElement.innerText || '').trim()")


def tab_to(page, label: str, limit: int = 80) -> None:
    for _ in range(limit):
        if focused_label(page) == label:
            return
        page.keyboard.press("Tab")
    raise AssertionError(f"Tab never reached {label!r}")


def test_a_whole_scene_placed_moved_and_turned_by_keyboard_only(stack, page) -> None:
    study = stack.create_study("keyboard", ["abstract_1"])
    participant = join_study(page, stack, study, "P-keys")
    view = wait_for_scene(page, stack, participant, "abstract_1")
    frame(page).evaluate("() => window.focus()")
    first = view.editor.scene.object_ids[0]
    for object_id in view.editor.scene.object_ids:
        tab_to(page, view.editor.scene.object(object_id).label)
        page.keyboard.press("Enter")
        wait_until(
            lambda: object_id in view.editor.layout.poses and view.editor.selected == object_id,
            what=f"{object_id} placed and selected",
        )
    # N cycles the selection; arrows move by the documented steps; Q / E turn by 15 degrees.
    while view.editor.selected != first:
        before = view.editor.selected
        page.keyboard.press("KeyN")
        wait_until(lambda: view.editor.selected != before, what="the next object selected")

    def pose() -> tuple[float, float, float]:
        p = view.editor.layout.poses[first]
        return (p.x, p.y, p.yaw)

    x, y, yaw = pose()
    # At a person's pace: each key's effect is on screen before the next key.
    for key, (dx, dy, dyaw) in [
        ("ArrowRight", (chrome.MOVE_STEP, 0, 0)),
        ("ArrowRight", (chrome.MOVE_STEP, 0, 0)),
        ("Shift+ArrowUp", (0, chrome.FINE_STEP, 0)),
        ("KeyQ", (0, 0, chrome.ROTATE_STEP)),
    ]:
        x, y, yaw = x + dx, y + dy, yaw + dyaw
        page.keyboard.press(key)
        wait_until(
            lambda expected=(x, y, yaw): np.allclose(pose(), expected, atol=1e-6),
            what=lambda expected=(x, y, yaw), key=key: f"{key}: {pose()} != {expected}",
        )
    assert camera_settled(view), "the keys moved the object, not the camera"
    # Pushed towards the front edge, the object stops there and the panel says why.
    (_, _), (y_min, _) = translation_limits(
        (view.editor.scene.surface.width, view.editor.scene.surface.depth),
        view.editor.scene.object(first).size[:2],
        view.editor.layout.poses[first].yaw,
    )
    while pose()[1] > y_min + 1e-9:
        before = pose()[1]
        page.keyboard.press("ArrowDown")
        wait_until(lambda: pose()[1] < before, what="the object moved towards the front edge")
    expect(ui(page).get_by_text("stopped at the edge")).to_be_visible()
    wait_until(lambda: saved_on_server(view), what="the keyboard arrangement stored")
    tab_to(page, "Finish")
    page.keyboard.press("Enter")
    expect(ui(page).get_by_text("All your arrangements have been stored")).to_be_visible()
    (row,) = [p for p in stack.participants(study) if p["participant_id"] == participant]
    assert row["state"] == "finished"


def test_an_older_tab_shows_it_is_inactive(stack, new_page) -> None:
    study = stack.create_study("two-tabs", ["abstract_1"])
    first = new_page()
    participant = join_study(first, stack, study, "P-tabs")
    old_view = wait_for_scene(first, stack, participant, "abstract_1")
    place_from_inventory(first, old_view, old_view.editor.scene.object_ids[0])
    expect(ui(first).get_by_text("All changes saved")).to_be_visible()

    second = first.context.new_page()
    second.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-tabs")
    wait_until(lambda: old_view.closed, what="the older tab displaced")
    wait_for_scene(second, stack, participant, "abstract_1")
    expect(ui(first).get_by_text("Continued in another tab")).to_be_visible()
    expect(ui(first).get_by_text("This tab is inactive").first).to_be_visible()
    expect(ui(first).get_by_text("All changes saved")).to_have_count(0)
    expect(ui(first).get_by_role("button", name="Finish")).to_have_count(0)


CAMERAS = {  # (position, look_at): the framing view, from above, low from the side
    "framing": None,
    "above": ((0.0, -0.35, 1.9), (0.0, 0.0, 0.0)),
    "low side": ((-1.25, -0.9, 0.45), (0.0, 0.05, 0.0)),
}


@pytest.mark.parametrize("camera", list(CAMERAS))
def test_drops_land_where_the_pointer_meets_the_table(stack, page, camera: str) -> None:
    study = stack.create_study(f"drops-{camera.replace(' ', '-')}", ["dining"])
    participant = join_study(page, stack, study, f"P-drops-{camera}")
    view = wait_for_scene(page, stack, participant, "dining")
    place_from_inventory(page, view, "plate")

    def aim_camera() -> None:
        """Until the browser itself reports the camera: the server's copy changes at once."""
        if CAMERAS[camera] is None:
            view.editor.reset_view()
            wait_until(lambda: camera_settled(view), what="the browser at the framing camera")
            return
        position, look_at = CAMERAS[camera]
        view.client.camera.position, view.client.camera.look_at = position, look_at
        wait_until(lambda: camera_reported_at(view, position, look_at), what="the browser at the new camera")

    aim_camera()
    size = view.editor.scene.object("plate").size
    (x0, x1), (y0, y1) = translation_limits((view.editor.scene.surface.width, view.editor.scene.surface.depth), size[:2], 0.0)
    targets = {
        "front left": (0.5 * x0, 0.5 * y0),
        "front right": (0.5 * x1, 0.5 * y0),
        "back left": (0.5 * x0, 0.5 * y1),
        "back right": (0.5 * x1, 0.5 * y1),
        "far edge": (0.0, y1 - 0.01),
    }
    for name, (tx, ty) in targets.items():
        for attempt in range(3):
            pose, seen = view.editor.layout.poses["plate"], reported_camera(view)
            # Grab the plate's near-left part: its centre is under the selected object's gizmo.
            offset = np.array([-0.25 * size[0], -0.25 * size[1], 0.0])
            grab = np.array([pose.x, pose.y, size[2] * 0.6]) + offset
            # Release where the grabbed point belongs when the plate's centre is at the target.
            start, end = to_pixels(page, view, np.array([grab, [tx + offset[0], ty + offset[1], grab[2]]]))
            mouse_drag(page, start, end, steps=15)
            if drag_outcome(view, "plate", pose, seen) == "moved":
                break
            # The busy software-rendered page took the grab as a camera turn: aim again, drag again.
            aim_camera()
        else:
            raise AssertionError(f"{name} at the {camera} camera: every grab turned the camera")
        wait_until(lambda: view.editor.nodes["plate"].grab_offset is None, what="the drag to end")
        stored = view.editor.layout.poses["plate"]
        error = float(np.hypot(stored.x - tx, stored.y - ty))
        assert error < 0.01, f"{name} at the {camera} camera: dropped {error * 100:.1f} cm from the pointer"
    wait_until(lambda: saved_on_server(view), what="the last drop stored")
