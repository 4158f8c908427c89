"""The load generator (benchmarks/viser_load.py) speaks viser's protocol as the browser does: the
same actions, once in headless Chromium and once through the generator, store the same
arrangements (read through the export)."""

from __future__ import annotations

import math

import httpx
import pytest
from playwright.sync_api import expect

from benchmarks import viser_load
from server import crud
from server.db import session_scope
from tests.kit.driver import (
    HTTP_TIMEOUT,
    angle_difference,
    drag_until,
    join_study,
    place_from_inventory,
    rotate_with_ring,
    saved_on_server,
    select_object,
    ui,
    unobstructed,
    wait_for_scene,
    wait_until,
)
from tests.kit.harness import run_async

pytestmark = pytest.mark.browser

SOURCES = ["abstract_2", "bathroom_shelf"]  # two small scenes made of their first objects
SCENES = ["loadgen_abstract", "loadgen_bathroom"]
OBJECTS = 3
TARGET = (0.35, 0.25)  # where the moved object is dragged to: the empty far right of the table
TURNS = 2  # clicks of "Rotate left 15°"
RING_DEGREES = 60.0


def add_small_scenes(stack) -> None:
    """Few objects, so the software-rendered browser has few clicks to make."""

    with session_scope(stack.settings) as session:
        for source, scene_id in zip(SOURCES, SCENES):
            scene = crud.catalogue_scene(session, source)
            crud.add_to_catalogue(session, scene.model_copy(update={"id": scene_id, "objects": scene.objects[:OBJECTS]}))


def browser_participant(stack, page, study: str) -> tuple[str, str]:
    """Place everything, drag one object, turn it with the buttons and the ring, next scene,
    place everything, finish. Returns (participant id, the moved object)."""
    participant_id = join_study(page, stack, study, external_id="P-browser")
    view = wait_for_scene(page, stack, participant_id, SCENES[0], timeout=120)  # a busy machine draws slowly
    for object_id in view.editor.scene.object_ids:
        place_from_inventory(page, view, object_id)
    mover = unobstructed(view, sorted(view.editor.scene.object_ids, key=lambda o: -math.prod(view.editor.scene.object(o).size)))

    def to_target() -> tuple[float, float]:
        pose = view.editor.layout.poses[mover]
        return TARGET[0] - pose.x, TARGET[1] - pose.y

    drag_until(page, view, lambda: mover, to_target, lambda: math.hypot(*to_target()) < 0.03, what=f"{mover} dragged")
    select_object(page, view, mover)
    for turn in range(1, TURNS + 1):
        ui(page).get_by_role("button", name="Rotate left 15°").click()
        wait_until(
            lambda t=turn: angle_difference(view.editor.layout.poses[mover].yaw, math.radians(15 * t)) < 1e-6, what=f"turn {turn}"
        )
    rotate_with_ring(page, view, mover, RING_DEGREES)
    wait_until(
        lambda: angle_difference(view.editor.layout.poses[mover].yaw, math.radians(15 * TURNS + RING_DEGREES)) < math.radians(8),
        what=lambda: (
            f"{mover} turned with the ring (yaw {math.degrees(view.editor.layout.poses[mover].yaw):.1f} deg, "
            f"asked {15 * TURNS + RING_DEGREES:.0f})"
        ),
    )
    wait_until(lambda: saved_on_server(view), what="autosave of scene 1")
    ui(page).get_by_role("button", name="Next scene").click()
    view = wait_for_scene(page, stack, participant_id, SCENES[1])
    for object_id in view.editor.scene.object_ids:
        place_from_inventory(page, view, object_id)
    ui(page).get_by_role("button", name="Finish").click()
    expect(ui(page).get_by_text("All your arrangements have been stored")).to_be_visible()
    return participant_id, mover


async def generated_participant(ws_url: str, mover: str) -> viser_load.ViserTab:
    """The same actions over the websocket."""
    tab = viser_load.ViserTab(ws_url)
    await viser_load.open_scene(tab)
    await viser_load.place_all(tab)
    await tab.drag_object(mover, *TARGET)
    await tab.until(lambda: math.dist(tab.pose(mover)[:2], TARGET) < 1e-6, what=f"{mover} dragged")
    for turn in range(1, TURNS + 1):
        await tab.click("Rotate left 15°")
        await tab.until(lambda t=turn: angle_difference(tab.pose(mover)[2], math.radians(15 * t)) < 1e-6, what=f"turn {turn}")
    await tab.turn_ring(mover, RING_DEGREES)
    await tab.until(
        lambda: tab.all_saved and tab.button("Next scene") and not tab.button("Next scene").get("disabled"), what="scene 1 saved"
    )
    assert await viser_load.next_scene(tab)
    await viser_load.place_all(tab)
    assert await viser_load.next_scene(tab)  # Finish: the panel says everything is stored
    await tab.close()
    return tab


def test_generator_stores_what_the_browser_stores(stack, page) -> None:
    add_small_scenes(stack)
    study = stack.create_study("loadgen", SCENES)
    page.context.set_default_timeout(120_000)  # software-rendered clicks take long on a busy machine
    browser_id, mover = browser_participant(stack, page, study)
    with httpx.Client(base_url=stack.api_url, timeout=HTTP_TIMEOUT) as http:
        ws_url = viser_load.enrol(http, study)
    run_async(generated_participant(ws_url, mover))

    dataset = stack.export(study)
    by_id = {p["id"]: p for p in dataset["participants"]}
    (generated_id,) = set(by_id) - {browser_id}
    for pid in (browser_id, generated_id):
        assert by_id[pid]["state"] == "finished"
        assert [a["state"] for a in by_id[pid]["arrangements"]] == ["submitted", "submitted"]

    def placements(pid: str) -> dict[tuple[str, str], dict]:
        return {(a["scene"], p["object"]): p for a in by_id[pid]["arrangements"] for p in a["placements"]}

    seen, made = placements(browser_id), placements(generated_id)
    assert seen.keys() == made.keys() and len(seen) == OBJECTS * len(SCENES)
    for key, b in seen.items():
        g = made[key]
        assert b["placed"] and g["placed"], key
        if key == (SCENES[0], mover):
            # A person's pointer lands within 3 cm and the ring within 8 degrees; the generator aims exactly.
            assert math.dist((g["x"], g["y"]), TARGET) < 1e-6 and math.dist((b["x"], b["y"]), TARGET) < 0.03
            assert angle_difference(g["yaw"], math.radians(15 * TURNS + RING_DEGREES)) < 1e-6
            assert angle_difference(b["yaw"], g["yaw"]) < math.radians(8)
        else:  # placed from the list in the same order: the same free spots, exactly
            assert (b["x"], b["y"], b["yaw"]) == pytest.approx((g["x"], g["y"], g["yaw"]), abs=1e-9), key
