"""A rater's whole journey in headless Chromium: the rating link, every arrangement rated with
real gestures (slider drags, slider keys, a number clicked, a digit key), a reload in the middle,
going back once, submit.
The results then hold exactly those ratings, and no method name ever reached the page (HTML,
HTTP answers or websocket frames)."""

from __future__ import annotations

import csv
import io

import httpx
import pytest
from playwright.sync_api import expect

from model.methods.base import available_methods, save_method
from server import crud, datasets, model_registry
from server.db import session_scope
from server.model_commands import fit_method
from server.ui.rating import UNRATED
from sim_scenes.simulated import simulate_dataset
from tests.kit.driver import HTTP_TIMEOUT, ui, wait_until

pytestmark = pytest.mark.browser

STUDY = "rate-journey"


@pytest.fixture(scope="module")
def rating_round(stack, tmp_path_factory) -> dict:
    """A simulated study (dining), a quickly fitted NeatNet and a round for one test participant:
    five arrangements (the known-scene methods) to rate."""

    work = tmp_path_factory.mktemp("rating-journey")
    dataset, _ = simulate_dataset(STUDY, ["dining"], 6, seed=3)
    method, split = fit_method(dataset, "NeatNet", ["dining"], n_test=2, seed=0, epochs=3, work_dir=work, overrides={"lr": 0.02})
    save_method(method, work / "neatnet.pt")
    with session_scope(stack.settings) as session:
        datasets.import_dataset(session, dataset)
        model_registry.register_version(
            session, crud.get_study(session, STUDY), work / "neatnet.pt", stack.settings.data_dir / "models", activate=True
        )
    body = {"name": "journey", "participants": split.test_ids[:1], "experiments": ["known-scene"]}
    # Generated in a background process at the lowest CPU priority (SCHED_IDLE, server/jobs.py),
    # which a busy machine serves last: minutes, within the suite's 600 s per test.
    r = stack.http.post(f"/api/studies/{STUDY}/rating-rounds", json=body, timeout=480)
    assert r.status_code == 201, r.text
    (rater,) = r.json()["raters"]
    assert rater["items"] == 5
    return rater


def method_names() -> list[str]:
    return [n.lower() for n in available_methods()]


def leaked(text: str | bytes) -> list[str]:
    lowered = (text.decode("utf-8", "replace") if isinstance(text, bytes) else text).lower()
    return [n for n in method_names() if n in lowered]


def contents(page) -> str:
    """The HTML of the page and of the 3D app's frame."""
    return page.content() + "".join(frame.content() for frame in page.main_frame.child_frames)


def stored_ratings(stack, token: str) -> list[float | None]:
    items = httpx.get(
        f"{stack.api_url}/api/rater/items", headers={"Authorization": f"Bearer {token}"}, timeout=HTTP_TIMEOUT
    ).json()["items"]
    return [i["rating"] for i in items]


def live_view(stack, old=None):
    """The rater's tab as the server sees it, once its first arrangement is shown."""
    front_end = stack.study_ui.rating
    return wait_until(
        lambda: (v := front_end.newest_view()) is not None and v is not old and v.slider is not None and v,
        timeout=60,
        what="the rater's 3D view",
    )


# The slider's number box: its value, whether its text is drawn (not transparent), and what is
# drawn over it instead.
NUMBER_BOX_JS = """() => { const input = document.querySelector('.mantine-Slider-root + .mantine-NumberInput-root input');
  return [input.getAttribute('value'), getComputedStyle(input).color !== 'rgba(0, 0, 0, 0)',
          getComputedStyle(input.parentElement, '::after').content]; }"""


def number_box(page) -> tuple[str, bool, str]:
    frame = page.main_frame.child_frames[0]
    return tuple(frame.evaluate(NUMBER_BOX_JS))


def slider_value(page) -> float:
    return float(ui(page).get_by_role("slider").get_attribute("aria-valuenow"))


def steady_box(locator) -> dict:
    """The element's box once the panel has stopped moving (docking, fonts, first renders)."""
    boxes = [locator.bounding_box()]

    def settled() -> bool:
        boxes.append(locator.bounding_box())
        return boxes[-1] is not None and boxes[-1] == boxes[-2]

    wait_until(settled, interval=0.2, what="the slider to stop moving")
    return boxes[-1]


def drag_slider_to(page, fraction: float) -> None:
    """Grab the thumb with the mouse and drag it along the track to `fraction` of its length
    (again if the page was too busy to take the first drag)."""
    before = slider_value(page)
    for _ in range(3):
        _drag_slider_once(page, fraction)
        if slider_value(page) != before:
            return


def _drag_slider_once(page, fraction: float) -> None:
    thumb = ui(page).get_by_role("slider")
    thumb_box = steady_box(thumb)
    track = thumb.locator("xpath=..").bounding_box()
    start = (thumb_box["x"] + thumb_box["width"] / 2, thumb_box["y"] + thumb_box["height"] / 2)
    end_x = track["x"] + fraction * track["width"]
    page.mouse.move(*start)
    page.mouse.down()
    for step in range(1, 11):
        page.mouse.move(start[0] + (end_x - start[0]) * step / 10, start[1])
        page.wait_for_timeout(20)  # pacing of a human drag, not a wait for a condition
    page.mouse.up()


def key_slider_to(page, value: float, step: float = 0.5, top: float = 10.0) -> None:
    """Focus the thumb, then Home + arrow-right steps (or End + arrow-left steps) to `value`."""
    ui(page).get_by_role("slider").focus()
    up = round((value - UNRATED) / step)
    down = round((top - value) / step)
    page.keyboard.press("Home" if up <= down else "End")
    for _ in range(min(up, down)):
        page.keyboard.press("ArrowRight" if up <= down else "ArrowLeft")


def rate_current(page, stack, view, index: int, gesture, token: str) -> float:
    expect(ui(page).get_by_text(f"Arrangement {index + 1} of 5")).to_be_visible(timeout=60_000)
    before = view.items[index].rating
    gesture()
    wait_until(lambda: view.items[index].rating not in (None, before), what=f"the server got a rating for item {index}")
    wait_until(lambda: slider_value(page) == view.items[index].rating, what="the slider showing the rating")
    value = view.items[index].rating
    wait_until(lambda: stored_ratings(stack, token)[index] == value, what=f"rating {value} autosaved")
    return value


def test_rater_journey(stack, page, rating_round: dict) -> None:
    token = rating_round["token"]
    frames: list[str | bytes] = []
    answers: list = []
    page.on("websocket", lambda ws: (ws.on("framereceived", frames.append), ws.on("framesent", frames.append)))
    page.on("response", answers.append)

    # --- the link: token in the fragment, moved to localStorage, hand-off to the 3D view --------
    page.goto(f"{stack.api_url}/rate#{token}")
    expect(page.get_by_text("You will see 5 arrangements")).to_be_visible()
    assert "#" not in page.url and token not in page.url
    for answer in answers:
        if answer.ok and "json" in (answer.headers.get("content-type") or ""):
            assert not leaked(answer.text()), answer.url
    assert not leaked(page.content())
    page.get_by_role("button", name="Start rating").click()
    page.wait_for_url("**/rate/3d")
    assert token not in page.url

    view = live_view(stack)
    given: list[float] = []
    expect(ui(page).get_by_role("button", name="Back")).to_be_disabled()
    next_button = ui(page).get_by_role("button", name="Next")
    expect(next_button).to_be_disabled()  # rate first
    expect(ui(page).get_by_text("Not rated yet")).to_be_visible()  # no preset value
    assert slider_value(page) == UNRATED
    assert number_box(page) == (str(UNRATED), False, '"–"')  # a dash, not "-0.5"
    given.append(rate_current(page, stack, view, 0, lambda: drag_slider_to(page, 0.8), token))
    wait_until(lambda: number_box(page) == (f"{given[0]:g}", True, "none"), what="the number box showing the rating")
    expect(next_button).to_be_enabled()
    next_button.click()
    given.append(rate_current(page, stack, view, 1, lambda: key_slider_to(page, 3.5), token))
    assert given[1] == 3.5
    next_button.click()
    expect(ui(page).get_by_text("Arrangement 3 of 5")).to_be_visible()
    assert not leaked(contents(page))

    # --- reload in the middle: the same rater, back at the first unrated arrangement --------------
    page.reload()
    view = live_view(stack, old=view)
    expect(ui(page).get_by_text("Arrangement 3 of 5")).to_be_visible(timeout=60_000)
    assert [i.rating for i in view.items[:2]] == given

    # --- go back once, see the stored rating, change it --------------------------------------
    ui(page).get_by_role("button", name="Back").click()
    expect(ui(page).get_by_text("Arrangement 2 of 5")).to_be_visible()
    assert slider_value(page) == given[1]
    given[1] = rate_current(
        page,
        stack,
        view,
        1,
        lambda: (ui(page).get_by_role("slider").focus(), page.keyboard.press("ArrowLeft"), page.keyboard.press("ArrowLeft")),
        token,
    )
    assert given[1] == 2.5
    ui(page).get_by_role("button", name="Next").click()

    # 5 (or any value) in one action: one click on a number, or one digit key.
    given.append(rate_current(page, stack, view, 2, lambda: ui(page).get_by_role("button", name="5", exact=True).click(), token))
    assert given[2] == 5.0
    ui(page).get_by_role("button", name="Next").click()
    given.append(rate_current(page, stack, view, 3, lambda: page.keyboard.press("Digit7"), token))
    assert given[3] == 7.0
    ui(page).get_by_role("button", name="Next").click()
    submit = ui(page).get_by_role("button", name="Submit ratings")
    expect(submit).to_be_disabled()
    given.append(rate_current(page, stack, view, 4, lambda: drag_slider_to(page, 0.62), token))
    assert not leaked(contents(page))
    submit.click()
    expect(ui(page).get_by_text("All your ratings have been stored")).to_be_visible()

    # --- the results hold exactly those ratings ------------------------------------------------
    assert stored_ratings(stack, token) == given
    table = stack.http.get("/api/rating-rounds/journey/results?format=csv").text
    rows = sorted(csv.DictReader(io.StringIO(table)), key=lambda r: int(r["position"]))
    assert [float(r["rating"]) for r in rows] == given
    result = stack.http.get("/api/rating-rounds/journey/results").json()
    assert result["raters_finished"] == 1
    by_method = {r["method"]: float(r["rating"]) for r in rows}
    assert {c["method"]: c["mean"] for c in result["cells"]} == by_method and {c["n"] for c in result["cells"]} == {1}
    assert result["neatnet_above_pose_graph"] == (1.0 if by_method["NeatNet"] > by_method["Pose-Graph"] else 0.0)

    # --- nothing on the wire ever named a method ------------------------------------------------
    assert frames, "no websocket frames were recorded"
    assert not [f for f in frames if leaked(f)]
