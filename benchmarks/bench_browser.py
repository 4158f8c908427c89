"""Participant front end in headless Debian Chromium (software WebGL): time to interactive,
server memory per connected participant, autosave latency during a real mouse drag, and the
first scene while 200 silent websocket sockets are open (next to an idle server, same run).

The REST API and the viser app run in this process, as `tidysim serve` runs them (SQLite), so
this process's resident memory is the server's. Prints Markdown and, with --write, replaces the
"Participant front end" section of docs/benchmarks.md.

    .venv/bin/python benchmarks/bench_browser.py --write
    .venv/bin/python benchmarks/bench_browser.py --flood-only --write   # only the flood section
    .venv/bin/python benchmarks/bench_browser.py --tti-only --write     # only start-to-interactive
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import viser
from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.report import replace_section
from sim_scenes.catalog import load_scene
from tests.kit.driver import (
    VIEWPORT,
    Stack,
    drag_object,
    join_study,
    launch_chromium,
    place_from_inventory,
    saved_on_server,
    ui,
    unobstructed,
    wait_for_scene,
    wait_until,
)
from tests.kit.flood import SilentSockets

REPO = Path(__file__).resolve().parents[1]
SCENE = "dining"
FLOOD_SOCKETS = 200


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def time_to_interactive(stack: Stack, browser, runs: int) -> dict[str, list[float]]:
    """Per fresh participant: study link -> consent shown; Start -> 3D scene usable (loading
    screen gone, framed camera reported, inventory buttons clickable). Each run is followed by one of the reference, an empty
    viser page (empty_viser_page), so both see the same load on a shared machine."""

    study = stack.create_study(f"bench-tti-{int(time.time())}", [SCENE])
    first_label = load_scene(REPO / "sim_scenes" / f"{SCENE}.yaml").objects[0].label
    empty_server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    empty_server.on_client_connect(lambda client: client.gui.add_markdown("empty page ready"))
    times: dict[str, list[float]] = {"landing": [], "scene": [], "empty": []}
    try:
        for i in range(runs):
            context = browser.new_context(viewport=VIEWPORT)
            page = context.new_page()
            t0 = time.perf_counter()
            page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=tti-{i}")
            page.get_by_role("button", name="I agree").wait_for()
            times["landing"].append(time.perf_counter() - t0)
            page.get_by_role("button", name="I agree").click()
            page.get_by_role("button", name="Start").wait_for()
            (participant,) = [p["participant_id"] for p in stack.participants(study) if p["external_id"] == f"tti-{i}"]
            t1 = time.perf_counter()
            page.get_by_role("button", name="Start").click()
            # Playwright sets up its own script in each new document on its first query there
            # (0.1-0.3 s in the 3D app's busy page): asked from the start, as the empty page's
            # wait is, that overlaps the page's start instead of following it. The end is the
            # same: every condition below holds.
            ui(page).get_by_role("button", name=first_label, exact=True).wait_for(state="visible", timeout=90_000)
            wait_for_scene(page, stack, participant, SCENE, timeout=90)
            ui(page).get_by_role("button", name=first_label, exact=True).wait_for(state="visible")
            times["scene"].append(time.perf_counter() - t1)
            context.close()
            times["empty"].append(empty_viser_page(browser, empty_server.get_port()))
    finally:
        empty_server.stop()
    return times


def empty_viser_page(browser, port: int) -> float:
    """The reference for time to interactive: a bare viser server whose connect callback adds one
    line of text; page opened -> that text visible (viser's own start-up, websocket, first camera
    message, one GUI element), in a fresh context."""
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        t0 = time.perf_counter()
        page.goto(f"http://127.0.0.1:{port}/")
        page.get_by_text("empty page ready").wait_for()
        return time.perf_counter() - t0
    finally:
        context.close()


def first_scene(stack: Stack, browser, study: str, external_id: str) -> float:
    """A fresh participant: "Start" -> 3D scene interactive, in seconds."""
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID={external_id}")
        page.get_by_role("button", name="I agree").click()
        page.get_by_role("button", name="Start").wait_for()
        (participant,) = [p["participant_id"] for p in stack.participants(study) if p["external_id"] == external_id]
        t0 = time.perf_counter()
        page.get_by_role("button", name="Start").click()
        view = wait_for_scene(page, stack, participant, SCENE, timeout=120)
        ui(page).get_by_role("button", name=view.editor.scene.objects[0].label, exact=True).wait_for(state="visible")
        return time.perf_counter() - t0
    finally:
        context.close()


def first_scene_under_flood(stack: Stack, browser, runs: int) -> dict[str, list[float]]:
    """Alternating: a participant's first scene on the idle server, then with FLOOD_SOCKETS
    sockets open that completed viser's handshake and then stay silent (half sent one camera
    message, half nothing; half from one address, half from 100 others)."""

    study = stack.create_study(f"bench-flood-{int(time.time())}", [SCENE])
    times: dict[str, list[float]] = {"idle": [], "flood": []}
    for i in range(runs):
        times["idle"].append(first_scene(stack, browser, study, f"idle-{i}"))
        with SilentSockets(stack.ui.get_port()) as flood:
            half = FLOOD_SOCKETS // 2
            flood.open(half, ["127.0.0.2"], speak=True)
            flood.open(half, [f"127.0.1.{k}" for k in range(1, 101)], speak=i % 2 == 0)
            times["flood"].append(first_scene(stack, browser, study, f"flood-{i}"))
    return times


def flood_section(times: dict[str, list[float]], load_before: float, load_after: float) -> str:
    ratio = statistics.median(times["flood"]) / statistics.median(times["idle"])
    return f"""Command: `.venv/bin/python benchmarks/bench_browser.py --flood-only --write` (REST API + viser
app in one process on SQLite; headless Debian Chromium, software WebGL, scene `{SCENE}`; load
average {load_before:.1f} before, {load_after:.1f} after, on 2 shared cores). Each run measures a fresh
participant's "Start" -> first scene interactive on the idle server, then again while
{FLOOD_SOCKETS} raw sockets that completed viser's websocket handshake (with a made-up ticket)
stay open without reading or answering: {FLOOD_SOCKETS // 2} from one address sending one camera
message each, {FLOOD_SOCKETS // 2} from 100 other addresses (camera message or nothing).

| first scene | result |
|---|---|
| idle server | {describe(times["idle"])} |
| {FLOOD_SOCKETS} silent sockets open | {describe(times["flood"])} |
| ratio of medians (flood / idle) | **{ratio:.2f}x** (target: within 2x) |

Before the connection guard (`server/ui/viser_compat.py` ConnectionGuard, and no blocking
localStorage read at start-up), the same command on the previous code (commit ece940f, load
average 9.7, n=2) gave a median of 41.0 s with the flood against 6.75 s idle (**6.1x**): each
silent tab held one of viser's 32 pool threads for a 10 s browser round trip."""


def tti_section(tti: dict[str, list[float]], runs: int, load_before: float, load_after: float) -> str:
    ratio = statistics.median(tti["scene"]) / statistics.median(tti["empty"])
    return f"""Command: `flock /tmp/bench.lock nice -n 0 .venv/bin/python benchmarks/bench_browser.py --tti-only --runs {runs} --write`
(as in "Participant front end", start-to-interactive only; load average {load_before:.1f} before,
{load_after:.1f} after, on 2 cores: the benchmark ran alone under the benchmark lock, other test
runs outside it). Each participant's run is followed by one of the empty viser page, so both see
the same load.

| measure | result |
|---|---|
| "Start" -> 3D scene interactive (loading screen gone, framed camera, inventory clickable) | {describe(tti["scene"])} |
| reference: an empty viser page (opened -> one line of GUI text shown), one after each run | {describe(tti["empty"])} |
| ratio of medians (scene / empty viser page) | **{ratio:.2f}x** |

On "Start" the landing page becomes the frame page without loading it (it carries the frame page's
body: server/api/pages.py frame_template, static/simulator.js `open`), so the 3D app's page is asked
for 0.01-0.06 s after the page sees the click; nothing of the 3D app is fetched before "Start" (its page, the one
file it loads, is as cold as the empty page's). What the 3D app sends first is the visible scene only: the room, the objects already on the
surface (none on a fresh dining table: an object's nodes go out when it is first placed) and the
side panel; the theme goes once with viser's initial state. The side panel is docked as the tab
connects; the scene, its panel and the camera go out as soon as the REST calls answer, the camera
framed for the docked canvas the window's size gives (the frame page adds it to the websocket URL;
server/ui/app.py, chrome.docked_canvas), not for one the browser reports a round trip later (a
reconnected tab, which shows its scene, still waits for that). The loading screen goes once the 3D
app has drawn one frame after that (server/ui/chrome.py). Under software WebGL (this Chromium:
SwiftShader) the frame page opens the 3D app at half a canvas pixel per CSS pixel (static/simulator.js)."""


def memory_per_participant(stack: Stack, browser, extra: int) -> tuple[float, float, float]:
    """RSS with one participant connected (caches warm), then with `extra` more at once."""
    study = stack.create_study(f"bench-mem-{int(time.time())}", [SCENE])
    contexts = []
    try:

        def connect(i: int) -> None:
            context = browser.new_context(viewport=VIEWPORT)
            contexts.append(context)
            page = context.new_page()
            participant = join_study(page, stack, study, f"mem-{i}")
            wait_for_scene(page, stack, participant, SCENE, timeout=120)

        connect(0)
        base = rss_mib()
        for i in range(1, extra + 1):
            connect(i)
        wait_until(lambda: len(stack.study_ui.views) >= extra + 1, what="all participants connected")
        loaded = rss_mib()
        return base, loaded, (loaded - base) / extra
    finally:
        for context in contexts:
            context.close()


def autosave_during_drag(stack: Stack, browser, drags: int) -> tuple[list[float], list[float]]:
    """Drag the plate back and forth with real mouse events. Returns (PUT round trips, change ->
    stored latencies), both in seconds; the second includes the debounce (0.3 s after the last
    change, at most 1 s after the first unsaved one)."""
    study = stack.create_study(f"bench-drag-{int(time.time())}", [SCENE])
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        participant = join_study(page, stack, study, "drag")
        view = wait_for_scene(page, stack, participant, SCENE, timeout=90)
        place_from_inventory(page, view, "plate")
        wait_until(lambda: saved_on_server(view), what="the plate stored")
        round_trips: list[float] = []
        api = view.api
        original = api.save_draft

        def timed_save(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                round_trips.append(time.perf_counter() - t0)

        api.save_draft = timed_save
        saved_before = len(view.editor.autosaver.timings)
        for i in range(drags):
            drag_object(page, view, unobstructed(view, ["plate"]), 0.0, 0.12 if i % 2 == 0 else -0.12)
        wait_until(lambda: saved_on_server(view), what="the last drag stored")
        latencies = [t.confirmed_at - t.changed_at for t in view.editor.autosaver.timings[saved_before:]]
        return round_trips, latencies
    finally:
        context.close()


def describe(values: list[float], scale: float = 1.0, unit: str = "s", digits: int = 2) -> str:
    values = sorted(v * scale for v in values)
    p95 = values[min(len(values) - 1, int(round(0.95 * (len(values) - 1))))]
    return (
        f"median {statistics.median(values):.{digits}f} {unit}, p95 {p95:.{digits}f} {unit}, "
        f"max {values[-1]:.{digits}f} {unit} (n={len(values)})"
    )


def with_stack_and_browser(measure):
    """`measure(stack, browser)` on a fresh study server and Chromium, both stopped afterwards."""

    with tempfile.TemporaryDirectory() as tmp:
        stack = Stack(Path(tmp))
        try:
            with sync_playwright() as playwright:
                browser = launch_chromium(playwright)
                result = measure(stack, browser)
                browser.close()
                return result
        finally:
            stack.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5, help="fresh participants for time to interactive")
    parser.add_argument("--participants", type=int, default=4, help="extra participants connected at once")
    parser.add_argument("--drags", type=int, default=6)
    parser.add_argument("--flood-runs", type=int, default=3, help="participants per side in the flood measure")
    parser.add_argument("--flood-only", action="store_true", help="only the flood measure")
    parser.add_argument("--tti-only", action="store_true", help="only start-to-interactive next to the empty viser page")
    parser.add_argument("--write", action="store_true", help="replace the section in docs/benchmarks.md")
    args = parser.parse_args(argv)

    load_before = os.getloadavg()[0]
    if args.flood_only:
        times = with_stack_and_browser(lambda stack, browser: first_scene_under_flood(stack, browser, args.flood_runs))
        body = flood_section(times, load_before, os.getloadavg()[0])
        print(body)
        if args.write:
            replace_section("Simulator under a websocket flood", body)
        return 0
    if args.tti_only:
        tti = with_stack_and_browser(lambda stack, browser: time_to_interactive(stack, browser, args.runs))
        body = tti_section(tti, args.runs, load_before, os.getloadavg()[0])
        print(body)
        if args.write:
            replace_section("Start to interactive", body)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        stack = Stack(Path(tmp))
        try:
            with sync_playwright() as playwright:
                browser = launch_chromium(playwright)
                rss_idle = rss_mib()
                tti = time_to_interactive(stack, browser, args.runs)
                base, loaded, per_participant = memory_per_participant(stack, browser, args.participants)
                round_trips, latencies = autosave_during_drag(stack, browser, args.drags)
                browser.close()
        finally:
            stack.stop()
    load_after = os.getloadavg()[0]
    body = f"""Command: `.venv/bin/python benchmarks/bench_browser.py --write` (REST API + viser app in one
process on SQLite, as `tidysim serve`; headless Debian Chromium with software WebGL (SwiftShader),
{VIEWPORT["width"]}x{VIEWPORT["height"]} window, scene `{SCENE}`; load average {load_before:.1f} before,
{load_after:.1f} after, on 2 shared cores).

| measure | result |
|---|---|
| study link -> consent page shown | {describe(tti["landing"])} |
| "Start" -> 3D scene interactive (loading screen gone, framed camera, inventory clickable) | {describe(tti["scene"])} |
| reference: an empty viser page (opened -> one line of GUI text shown; one after each run above) | {describe(tti["empty"])} |
| ratio of medians (scene / empty viser page) | **{statistics.median(tti["scene"]) / statistics.median(tti["empty"]):.2f}x** |
| server memory, idle after start-up | {rss_idle:.0f} MiB |
| server memory, 1 participant connected -> {1 + args.participants} connected | {base:.0f} MiB -> {loaded:.0f} MiB: **{per_participant:.1f} MiB per participant** |
| autosave PUT round trip during a drag (viser app -> REST API -> SQLite) | {describe(round_trips, 1000, "ms", 1)} |
| change -> stored on the server during a drag (includes the 0.3 s / 1 s debounce) | {describe(latencies, 1000, "ms", 0)} |

Time to interactive is dominated by software WebGL in headless Chromium (the main thread is busy
rendering); a participant's browser with a GPU is faster. Chromium itself takes about 250 MiB per
page and is not counted in the server's memory."""
    print(body)
    if args.write:
        replace_section("Participant front end", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
