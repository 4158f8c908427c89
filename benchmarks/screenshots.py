"""Screenshots of the participant front end for the docs (docs/img/), taken in headless Debian
Chromium exactly as a participant on a laptop sees the app (and a phone and a tablet held
upright: SMALL_SCREENS).

    .venv/bin/python benchmarks/screenshots.py            # every bundled scene + the study pages
    .venv/bin/python benchmarks/screenshots.py office     # only some scenes

Each scene is shown with a tidy arrangement (a simulated participant's ideal one, seed 0) loaded
as the participant's draft, one object selected so its move/turn handles show. The study pages
(consent, instructions, the loading screen, finish) come from a one-scene study walked through
in the same browser.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server import handoffs
from server.db import session_factory
from server.links import HANDOFF_PARAM, frame_link, viser_link
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import ideal_arrangement, sample_profiles
from tests.kit.driver import DEVICES, Stack, launch_chromium, ui, wait_for_scene, wait_until

REPO = Path(__file__).resolve().parents[1]
SCENES = ["abstract_1", "abstract_2", "dining", "office", "bathroom_shelf"]
OUT = REPO / "docs" / "img"
VIEWPORT = {"width": 1366, "height": 768}
SELECTED = {"abstract_1": None, "abstract_2": None, "dining": "plate", "office": "mug", "bathroom_shelf": "tumbler"}
SMALL_SCREENS = {"phone": "dining", "tablet": "dining"}  # device (tests/kit/driver.py DEVICES) -> scene


def wait_for_still_frame(page, timeout: float = 60.0) -> bytes:
    """Screenshots until two in a row are identical: meshes have loaded and nothing moves."""
    previous = [b""]

    def still() -> bytes | None:
        shot = page.screenshot()
        same = hashlib.sha1(shot).digest() == hashlib.sha1(previous[0]).digest()
        previous[0] = shot
        return shot if same else None

    shot = wait_until(still, timeout=timeout, interval=0.3, what="a still frame")
    if not isinstance(shot, bytes):  # wait_until answers still()'s first truthy value: a screenshot
        raise TypeError(f"a still frame is a screenshot's bytes, not {type(shot).__name__}")
    return shot


def open_scene_with_arrangement(stack: Stack, page, scene_id: str) -> object:
    """Enrol a participant through the API, store a tidy draft, open the 3D app as them."""
    study = stack.create_study(f"shots-{scene_id}-{int(time.time() * 1000)}", [scene_id])
    enrolled = stack.http.post(f"/api/studies/{study}/enrol", json={"external_id": None, "consent": True})
    assert enrolled.status_code in (200, 201), enrolled.text
    token, participant_id = enrolled.json()["token"], enrolled.json()["participant_id"]
    auth = {"Authorization": f"Bearer {token}"}
    served = stack.http.get(f"/api/participant/scenes/{scene_id}", headers=auth).json()["scene"]
    served_ids = {o["id"] for o in served["objects"]}
    profile = sample_profiles(1, seed=0)[0]
    placements = [p.model_dump() for p in ideal_arrangement(profile, get_scene(scene_id)) if p.object in served_ids]
    saved = stack.http.put(f"/api/participant/scenes/{scene_id}/draft", headers=auth, json={"seq": 1, "placements": placements})
    assert saved.status_code == 200, saved.text
    with session_factory(stack.settings)() as session:
        ticket = handoffs.issue(session, "participant", study, token)
    page.goto(stack.api_url + frame_link(f"/study/{study}/3d", viser_link(stack.ui.url, HANDOFF_PARAM, f"{study}.{ticket}")))
    return wait_for_scene(page, stack, participant_id, scene_id, timeout=90)


def shoot_scene(stack: Stack, browser, scene_id: str, device: str | None = None) -> Path:
    options = {"viewport": VIEWPORT} if device is None else DEVICES[device]
    context = browser.new_context(**options)
    try:
        page = context.new_page()
        view = open_scene_with_arrangement(stack, page, scene_id)
        if SELECTED.get(scene_id):
            view.editor.select(SELECTED[scene_id])
        wait_for_still_frame(page)
        path = OUT / (f"scene-{scene_id}.png" if device is None else f"scene-{scene_id}-{device}.png")
        page.screenshot(path=str(path))
        return path
    finally:
        context.close()


def shoot_study_pages(stack: Stack, browser) -> list[Path]:
    """Consent, instructions, the loading screen, the first scene and the finish page of a
    one-scene study."""
    study = stack.create_study(
        "shots-pages",
        ["abstract_1"],
        title="Tidy up: how do you like things arranged?",
        consent_text=(
            "This study records how you arrange objects in a few 3D scenes (about 5 minutes). "
            "We store the positions you choose and, if given, your participant id; nothing else.\n\n"
            "You may stop at any time."
        ),
        instructions="Arrange each scene the way you find tidiest. There are no right answers.",
        completion_code="C1A2B3C4",
    )
    context = browser.new_context(viewport=VIEWPORT)
    paths = []
    try:
        page = context.new_page()
        page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=5f1e0c")
        page.get_by_role("button", name="I agree").wait_for()
        paths.append(OUT / "page-consent.png")
        page.screenshot(path=str(paths[-1]))
        page.get_by_role("button", name="I agree").click()
        page.get_by_role("button", name="Start").wait_for()
        paths.append(OUT / "page-instructions.png")
        page.screenshot(path=str(paths[-1]))
        page.get_by_role("button", name="Start").click()
        page.locator("#loading").wait_for(state="visible")
        paths.append(OUT / "page-loading.png")
        page.screenshot(path=str(paths[-1]))
        (row,) = stack.participants(study)
        view = wait_for_scene(page, stack, row["participant_id"], "abstract_1", timeout=90)
        wait_for_still_frame(page)
        paths.append(OUT / "page-scene-start.png")
        page.screenshot(path=str(paths[-1]))
        for object_id in view.editor.scene.object_ids:  # (placing by clicks is the browser tests' subject)
            view.editor.place(object_id)
        ui(page).get_by_role("button", name="Finish").click()
        ui(page).get_by_text("C1A2B3C4").wait_for()
        wait_for_still_frame(page)
        paths.append(OUT / "page-finished.png")
        page.screenshot(path=str(paths[-1]))
    finally:
        context.close()
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", default=SCENES, help="scene ids (default: all bundled)")
    parser.add_argument("--no-pages", action="store_true", help="skip consent / instructions / finish")
    parser.add_argument("--no-small-screens", action="store_true", help="skip the phone and tablet")
    args = parser.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)

    with tempfile.TemporaryDirectory() as tmp:
        stack = Stack(Path(tmp))
        try:
            with sync_playwright() as playwright:
                browser = launch_chromium(playwright)
                for scene_id in args.scenes:
                    print(shoot_scene(stack, browser, scene_id).relative_to(REPO))
                if not args.no_small_screens:
                    for device, scene_id in SMALL_SCREENS.items():
                        print(shoot_scene(stack, browser, scene_id, device).relative_to(REPO))
                if not args.no_pages:
                    for path in shoot_study_pages(stack, browser):
                        print(path.relative_to(REPO))
                browser.close()
        finally:
            stack.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
