"""A whole study as a participant does it, in headless Chromium with real mouse events; then the
export holds exactly the poses the participant left (1 mm, 1 degree)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from playwright.sync_api import expect

from tests.kit.driver import (
    angle_difference,
    drag_until,
    place_from_inventory,
    rotate_with_ring,
    saved_on_server,
    select_object,
    ui,
    unobstructed,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser

SCENES = ["abstract_2", "bathroom_shelf"]  # an abstract and a real scene, 8 objects each


def bulkiest_first(view, object_ids: list[str]) -> list[str]:
    """Grab big objects: the centre of a thin one's bounding box (a razor) may be empty space,
    and a click there turns the camera instead."""
    return sorted(object_ids, key=lambda o: -np.prod(view.editor.scene.object(o).size))


def dropped(view, object_id: str) -> bool:
    """The server has handled the end of the drag of `object_id` (none of its updates is still on
    the way: a pose read now is the one the drag left)."""
    return view.editor.nodes[object_id].grab_offset is None


def test_whole_study_with_reload_and_export(stack, page) -> None:
    study = stack.create_study("journey", SCENES, completion_code="TIDY-2026", consent_text="Consent for the journey study.")
    page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-journey")
    expect(page.get_by_text("Consent for the journey study.")).to_be_visible()
    page.get_by_role("button", name="I agree").click()
    page.get_by_role("button", name="Start").click()
    page.wait_for_url("**/3d")
    (row,) = stack.participants(study)
    participant_id = row["participant_id"]
    final: dict[str, list[dict]] = {}

    # --- scene 1: place everything, drag one object, rotate it with the ring -------------------
    view = wait_for_scene(page, stack, participant_id, SCENES[0])
    next_button = ui(page).get_by_role("button", name="Next scene")
    expect(next_button).to_be_disabled()
    expect(ui(page).get_by_text(f"Scene 1 of {len(SCENES)}")).to_be_visible()
    for object_id in view.editor.scene.object_ids:
        place_from_inventory(page, view, object_id)
    expect(next_button).to_be_enabled()

    mover = unobstructed(view, bulkiest_first(view, view.editor.scene.object_ids))

    def to_target() -> tuple[float, float]:  # towards the empty far right of the table
        pose = view.editor.layout.poses[mover]
        return 0.35 - pose.x, 0.25 - pose.y

    # drag_until: a busy software-rendered page may take a first grab as a camera turn
    drag_until(
        page,
        view,
        lambda: mover,
        to_target,
        lambda: math.hypot(*to_target()) < 0.03 and dropped(view, mover),
        what=f"{mover} dragged to (0.35, 0.25)",
    )

    select_object(page, view, mover)
    yaw_before = view.editor.layout.poses[mover].yaw
    rotate_with_ring(page, view, mover, 60.0)
    wait_until(
        lambda: angle_difference(view.editor.layout.poses[mover].yaw, yaw_before + math.radians(60)) < math.radians(8),
        what=f"{mover} turned by 60 degrees",
    )
    wait_until(lambda: saved_on_server(view), what="autosave of scene 1")
    expect(ui(page).get_by_text("All changes saved")).to_be_visible()
    final[SCENES[0]] = view.editor.layout.placements()
    next_button.click()

    # --- scene 2: place half, reload, find the same state, finish ------------------------------
    view = wait_for_scene(page, stack, participant_id, SCENES[1])
    expect(ui(page).get_by_text(f"Scene 2 of {len(SCENES)}")).to_be_visible()
    half = view.editor.scene.object_ids[: len(view.editor.scene.object_ids) // 2]
    for object_id in half:
        place_from_inventory(page, view, object_id)
    nudged = unobstructed(view, bulkiest_first(view, half))
    y0 = view.editor.layout.poses[nudged].y
    dy = 0.06 if y0 < 0 else -0.06  # away from the nearer edge, which would stop it
    # Dropped before the autosave is checked: the arrangement is the one the drag left, not a
    # state before the drag's updates reached the server.
    drag_until(
        page,
        view,
        lambda: nudged,
        lambda: (0.0, y0 + dy - view.editor.layout.poses[nudged].y),
        lambda: abs(view.editor.layout.poses[nudged].y - y0) > 0.03 and dropped(view, nudged),
        what=f"{nudged} dragged before the reload",
    )
    wait_until(lambda: saved_on_server(view), what="autosave before the reload")
    poses_before_reload = dict(view.editor.layout.poses)

    page.reload()
    view = wait_for_scene(page, stack, participant_id, SCENES[1], old=view)
    assert view.editor.layout.poses == poses_before_reload  # same scene, same poses, no consent again
    for object_id in half:
        expect(ui(page).get_by_role("button", name=view.editor.scene.object(object_id).label, exact=True)).to_be_hidden()
    finish = ui(page).get_by_role("button", name="Finish")
    expect(finish).to_be_disabled()
    for object_id in view.editor.scene.object_ids[len(half) :]:
        place_from_inventory(page, view, object_id)
    moved = unobstructed(view, bulkiest_first(view, view.editor.scene.object_ids))
    x0 = view.editor.layout.poses[moved].x
    drag_until(
        page,
        view,
        lambda: moved,
        lambda: (-0.08 if x0 > 0 else 0.08, 0.0),
        lambda: abs(view.editor.layout.poses[moved].x - x0) > 0.04 and dropped(view, moved),
        what=f"{moved} dragged after the reload",
    )
    wait_until(lambda: saved_on_server(view), what="autosave of scene 2")
    final[SCENES[1]] = view.editor.layout.placements()
    finish.click()

    expect(ui(page).get_by_text("TIDY-2026")).to_be_visible()
    expect(ui(page).get_by_text("All your arrangements have been stored")).to_be_visible()

    # --- the export holds exactly those poses ---------------------------------------------------
    dataset = stack.export(study)
    (participant,) = [p for p in dataset["participants"] if p["id"] == participant_id]
    assert participant["state"] == "finished" and participant["external_id"] == "P-journey"
    for arrangement in participant["arrangements"]:
        assert arrangement["state"] == "submitted"
        exported = {p["object"]: p for p in arrangement["placements"]}
        for placement in final[arrangement["scene"]]:
            got = exported[placement["object"]]
            assert got["placed"] and placement["placed"]
            assert abs(got["x"] - placement["x"]) <= 1e-3 and abs(got["y"] - placement["y"]) <= 1e-3
            assert angle_difference(got["yaw"], placement["yaw"]) <= math.radians(1)
    # The dragged and rotated object really moved in the export, not only in the browser.
    first = {p["object"]: p for p in final[SCENES[0]]}[mover]
    assert math.hypot(first["x"] - 0.35, first["y"] - 0.25) < 0.03
    assert angle_difference(first["yaw"], yaw_before + math.radians(60)) < math.radians(8)
    assert np.isfinite([p["x"] for p in final[SCENES[1]]]).all()
