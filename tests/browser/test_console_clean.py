"""The 3D app's console stays free of errors while a participant drags, turns and zooms, by mouse
on a laptop and by touch on a phone (Chromium logs "Unable to preventDefault inside passive event
listener" when a handler cancels an event the browser registered as passive)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.kit.driver import (
    DEVICES,
    drag_object,
    join_study,
    place_from_inventory,
    rotate_with_ring,
    saved_on_server,
    scene_canvas_box,
    to_pixels,
    touch_drag,
    touch_gesture,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser


@pytest.mark.parametrize("device", ["laptop", "phone"])
def test_drags_turns_and_zooms_log_no_console_errors(stack, new_page, device: str) -> None:
    page = new_page(**DEVICES[device])
    errors: list[str] = []
    page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
    page.on("pageerror", lambda error: errors.append(str(error)))
    study = stack.create_study(f"console-{device}", ["dining"])
    participant = join_study(page, stack, study, f"P-console-{device}")
    view = wait_for_scene(page, stack, participant, "dining")
    place_from_inventory(page, view, "plate")
    canvas = scene_canvas_box(page)
    above = np.array([canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 4])
    spread = np.array([0.1 * canvas["width"], 0.0])
    if device == "phone":
        pose = view.editor.layout.poses["plate"]
        start, end = to_pixels(page, view, np.array([[pose.x, pose.y, 0.02], [pose.x + 0.1, pose.y, 0.02]]))
        touch_drag(page, start, end)  # the plate, or the camera if the finger missed it
        touch_drag(page, above - spread, above + spread)  # one finger on the floor turns the view
        touch_gesture(page, [(above - spread, above - 2 * spread), (above + spread, above + 2 * spread)])  # pinch
    else:
        drag_object(page, view, "plate", 0.1, 0.05)
        rotate_with_ring(page, view, "plate", 45)
        page.mouse.move(*above)
        page.mouse.wheel(0, 200)
    wait_until(lambda: saved_on_server(view), what="the last change stored")
    assert errors == []
