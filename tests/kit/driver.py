"""Driving the participant front end in headless Debian Chromium (Playwright), shared by the
browser tests and benchmarks/bench_browser.py. Never downloads a browser."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np

from server import crud
from server.config import Settings
from server.db import session_scope, upgrade
from server.ui import start_ui
from server.ui.geometry import project_to_pixels, wrap_angle
from server.ui.look import framing_camera
from tests.kit.api import LiveServer

CHROMIUM = "/usr/bin/chromium"
# Everything that shapes what the page renders is set here rather than left to the build Debian
# ships or its wrapper script (/usr/bin/chromium adds /etc/chromium.d's flags, e.g. GPU
# rasterisation and extensions): software WebGL, one device pixel per CSS pixel, no scrollbars
# taking room from the layout, no extensions.
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-dev-shm-usage",
    "--force-device-scale-factor=1",
    "--disable-gpu-rasterization",
    "--disable-extensions",
    "--hide-scrollbars",
    "--lang=en-US",
]
VIEWPORT = {"width": 1366, "height": 768}  # a common laptop screen
# A browser context's page: the viewport, its screen and pixel ratio, pointer and locale explicit.
CONTEXT_OPTIONS = {
    "viewport": VIEWPORT,
    "screen": VIEWPORT,
    "device_scale_factor": 1,
    "is_mobile": False,
    "has_touch": False,
    "locale": "en-US",
    "timezone_id": "UTC",
}


def _touch_screen(width: int, height: int) -> dict:
    """A touch screen of this size (CSS pixels) in Chromium's mobile emulation."""
    return {
        "viewport": {"width": width, "height": height},
        "screen": {"width": width, "height": height},
        "is_mobile": True,
        "has_touch": True,
    }


# Touch screens the 3D app is laid out for (server/ui/chrome.py): a phone and a tablet held upright,
# the phone held sideways, next to the laptop of CONTEXT_OPTIONS. Chromium's mobile emulation, one CSS pixel per device pixel
# (the flags above fix the ratio at 1 anyway).
DEVICES = {
    "phone": _touch_screen(390, 844),
    "tablet": _touch_screen(768, 1024),
    "phone-sideways": _touch_screen(844, 390),
    "laptop": {},
}
HTTP_TIMEOUT = 60.0  # seconds for one REST call of a test: a loaded machine answers slowly


def launch_chromium(playwright):
    # Playwright gives every launch a fresh temporary profile (the notes' --user-data-dir).
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)


def ui(page):
    """The 3D app inside the frame page (server/api/pages.py frame_page): the viser iframe."""
    return page.frame_locator("#simulator")


def wait_until(
    condition: Callable[[], object], timeout: float = 45.0, interval: float = 0.05, what: str | Callable[[], str] = ""
) -> object:
    """Poll a condition (no fixed sleeps): returns its first truthy value or fails after timeout
    (by default as long as Playwright waits for the page, tests/browser/conftest.py: a busy
    machine renders and saves slowly)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            described = what() if callable(what) else what
            raise AssertionError(f"timed out after {timeout:.0f}s waiting for {described or condition}")
        time.sleep(interval)


class Stack:
    """REST API (uvicorn thread, SQLite file) + viser UI in this process, as `tidysim serve` runs them."""

    def __init__(self, tmp: Path) -> None:
        url = f"sqlite:///{tmp / 'tidysim.db'}"
        upgrade(url)
        self.settings = Settings(
            database_url=url,
            data_dir=tmp / "data",
            enrol_rate_per_minute=100_000,
            auto_upgrade=False,
            host="127.0.0.1",
            ui_port=0,
        )
        self.api = LiveServer(self.settings)
        self.api_url = self.api.url
        self.ui = start_ui(self.settings, self.api_url)
        with session_scope(self.settings) as session:
            self.researcher_key = crud.create_api_key(session, "browser-tests")
        # httpx's 5 s default is shorter than an export or a study's creation can take on a busy machine.
        self.http = httpx.Client(
            base_url=self.api_url, headers={"Authorization": f"Bearer {self.researcher_key}"}, timeout=HTTP_TIMEOUT
        )

    @property
    def study_ui(self):
        return self.ui.study_ui

    def create_study(self, name: str, scenes: list[str], **fields) -> str:
        body = {
            "name": name,
            "title": fields.pop("title", f"Study {name}"),
            "scenes": scenes,
            "consent_text": fields.pop("consent_text", "We record how you arrange objects.\n\nNo names are stored."),
            "instructions": fields.pop("instructions", "Arrange the objects as you like them."),
            **fields,
        }
        response = self.http.post("/api/studies", json=body)
        assert response.status_code == 201, response.text
        return name

    def export(self, study: str) -> dict:
        response = self.http.get(f"/api/studies/{study}/export")
        assert response.status_code == 200, response.text
        return response.json()

    def participants(self, study: str) -> list[dict]:
        response = self.http.get(f"/api/studies/{study}/participants")
        assert response.status_code == 200, response.text
        return response.json()

    def view_of(self, participant_id: str):
        """The server-side view of a participant's live tab (the newest one)."""

        def find():
            views = [
                v
                for v in list(self.study_ui.views.values())
                if v.participant_id == participant_id and not v.closed and v.editor is not None
            ]
            return views[-1] if views else None

        return wait_until(find, what=f"a live view of participant {participant_id}")

    def restart_ui(self) -> None:
        """Stop the viser app and start a new one on the same port (a server restart)."""

        port = self.ui.get_port()
        self.ui.stop()
        # viser's stop() waits a bounded time for its event loop to close the listening socket; on
        # a busy machine it may still be open, and viser would then move to the next port.
        wait_until(lambda: port_is_free(self.settings.host, port), what=f"the UI port {port} released")
        self.ui = start_ui(self.settings.model_copy(update={"ui_port": port}), self.api_url)
        assert self.ui.get_port() == port, "the UI port was not free again"

    def stop(self) -> None:
        self.http.close()
        self.ui.stop()
        self.api.stop()


def port_is_free(host: str, port: int) -> bool:
    """Nothing listens on (host, port): a bind succeeds as asyncio's server would bind it
    (SO_REUSEADDR, so connections of the old server in TIME_WAIT do not count)."""
    with socket.socket() as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


@dataclass
class Participant:
    page: object
    stack: Stack
    participant_id: str = ""

    @property
    def view(self):
        return self.stack.view_of(self.participant_id)


def landing_url(stack: Stack, study: str, external_id: str | None = None) -> str:
    suffix = f"?PROLIFIC_PID={external_id}" if external_id else ""
    return f"{stack.api_url}/study/{study}{suffix}"


def participant_id_in_page(page) -> str:
    """The landing page keeps {token, participant_id} in its origin's localStorage."""
    return page.evaluate(
        "() => { for (const k of Object.keys(localStorage)) if (k.startsWith('tidysim:'))"
        " return JSON.parse(localStorage.getItem(k)).participant_id; return null; }"
    )


def wait_for_scene(page, stack: Stack, participant_id: str, scene_id: str, timeout: float = 60.0, old=None):
    """Wait until the participant's tab shows `scene_id` and its camera has been framed. After a
    reload, `old` is the tab's previous view: the server may not have seen it close yet."""

    def ready():
        views = [
            v
            for v in list(stack.study_ui.views.values())
            if v.participant_id == participant_id
            and not v.closed
            and v.editor is not None
            and v.editor.scene.id == scene_id
            and v is not old
        ]
        if not views:
            return None
        view = views[-1]
        return view if camera_settled(view) else None

    view = wait_until(ready, timeout=timeout, what=f"scene {scene_id}")
    ui(page).get_by_role("button", name="Reset view").wait_for(state="visible", timeout=timeout * 1000)
    page.locator("#loading").wait_for(state="hidden", timeout=timeout * 1000)
    return view


def reported_camera(view):
    """The camera the browser last reported (server/ui/camera.py), i.e. what it shows. viser's
    `view.client.camera` takes a camera the server assigns at once, before the browser shows it:
    waiting on that returns at once, and aiming with it aims at a picture not yet drawn."""
    return view.editor.camera.latest


def camera_settled(view) -> bool:
    """The browser has reported the framed camera (not viser's default one, nor one on the way)."""

    camera = reported_camera(view)
    if not camera.image_width:
        return False
    expected, _, _ = framing_camera(view.editor.scene, camera.image_width / camera.image_height)
    return bool(np.allclose(camera.position, expected, atol=0.02))


def camera_reported_at(view, position, look_at) -> bool:
    """The browser has reported the camera at `position`, looking at `look_at`."""
    camera = reported_camera(view)
    return bool(np.allclose(camera.position, position, atol=2e-3) and np.allclose(camera.look_at, look_at, atol=2e-3))


# The canvas viser draws the scene in: the largest drawing buffer of the page (the 3D app also
# holds other, empty canvases, and which comes first in the document is no promise).
SCENE_CANVAS_JS = """() => { const cs = Array.from(document.querySelectorAll('canvas'));
  let best = -1, area = 0;
  cs.forEach((c, i) => { if (c.width * c.height > area) { area = c.width * c.height; best = i; } });
  return best; }"""


def scene_canvas_box(page) -> dict:
    """The page-coordinate box of the 3D app's scene canvas (CSS pixels)."""
    frame = wait_until(
        lambda: page.main_frame.child_frames[0] if page.main_frame.child_frames else None, what="the 3D app's frame"
    )
    index = wait_until(lambda: (frame.evaluate(SCENE_CANVAS_JS) + 1) or None, what="the scene canvas") - 1
    return ui(page).locator("canvas").nth(index).bounding_box()


def to_pixels(page, view, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) to page coordinates, with the camera the browser last reported: its
    projection in drawing-buffer pixels, scaled to the canvas's CSS box on each axis."""
    camera = reported_camera(view)
    pixels = project_to_pixels(
        np.atleast_2d(points), camera.wxyz, camera.position, camera.fov, camera.image_width, camera.image_height
    )
    box = scene_canvas_box(page)
    scale = np.array([box["width"] / camera.image_width, box["height"] / camera.image_height])
    return pixels * scale + np.array([box["x"], box["y"]])


def mouse_drag(page, start: np.ndarray, end: np.ndarray, steps: int = 10) -> None:
    """A real pointer drag in small steps (so viser sees start, updates and end)."""
    page.mouse.move(float(start[0]), float(start[1]))
    page.mouse.down()
    for t in np.linspace(0, 1, steps)[1:]:
        point = start + t * (end - start)
        page.mouse.move(float(point[0]), float(point[1]))
        page.wait_for_timeout(30)  # pacing of a human drag, not a wait for a condition
    page.mouse.up()


# --- a participant's gestures ------------------------------------------------------------------


def join_study(page, stack: Stack, study: str, external_id: str | None = None) -> str:
    """Open the study link, consent, read the instructions, start; returns the participant id."""
    page.goto(landing_url(stack, study, external_id))
    page.get_by_role("button", name="I agree").click()
    page.get_by_role("button", name="Start").click()
    page.wait_for_url("**/3d")
    participant_id = participant_id_in_page_after_handoff(stack, study, external_id)
    return participant_id


def participant_id_in_page_after_handoff(stack: Stack, study: str, external_id: str | None) -> str:
    rows = [p for p in stack.participants(study) if p["external_id"] == external_id]
    assert len(rows) == 1, rows
    return rows[0]["participant_id"]


def place_from_inventory(page, view, object_id: str, attempts: int = 3) -> None:
    """Click the object's inventory button until the server has placed it. The inventory is laid
    out again after every placement; on a busy page a click can land while it moves and reach no
    button, so a button still shown after a while is clicked again (placing twice is a no-op)."""
    button = ui(page).get_by_role("button", name=view.editor.scene.object(object_id).label, exact=True)
    for attempt in range(1, attempts + 1):
        button.click()
        try:
            wait_until(lambda: object_id in view.editor.layout.poses, timeout=15, what=f"{object_id} placed")
            return
        except AssertionError:
            if attempt == attempts or not button.is_visible():  # gone: placed, only slow to arrive
                wait_until(lambda: object_id in view.editor.layout.poses, what=f"{object_id} placed")
                return


def grab_point(view, object_id: str) -> np.ndarray:
    """A point on the object's upper body, where a click hits the mesh."""
    pose = view.editor.layout.poses[object_id]
    height = view.editor.scene.object(object_id).size[2]
    return np.array([pose.x, pose.y, height * 0.6])


def _box_corners(view, object_id: str) -> np.ndarray:
    """The 8 corners of a placed object's (yaw-rotated) bounding box."""
    pose = view.editor.layout.poses[object_id]
    sx, sy, sz = view.editor.scene.object(object_id).size
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    local = np.array([[x, y] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)])
    xy = local @ np.array([[c, s], [-s, c]]) + np.array([pose.x, pose.y])
    return np.array([[x, y, z] for x, y in xy for z in (0.0, sz)])


def unobstructed(view, candidates: list[str]) -> str:
    """The first candidate whose grab point is not hidden behind another placed object (seen
    from the camera) nor under the selected object's gizmo, so a click lands on its own mesh."""
    cam = reported_camera(view)
    camera = cam.position

    def project(points: np.ndarray) -> np.ndarray:
        return project_to_pixels(points, cam.wxyz, camera, cam.fov, cam.image_width, cam.image_height)

    def outline(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pixels = project(points)
        return pixels.min(axis=0) - 6, pixels.max(axis=0) + 6

    for object_id in candidates:
        grab = grab_point(view, object_id)
        pixel = project(grab[None])[0]
        distance = np.linalg.norm(grab - camera)
        blockers = [
            o
            for o in view.editor.layout.poses
            if o != object_id and np.linalg.norm(_box_corners(view, o).mean(axis=0) - camera) < distance
        ]
        covered = any(
            (lo <= pixel).all() and (pixel <= hi).all() for lo, hi in (outline(_box_corners(view, o)) for o in blockers)
        )
        if view.editor.selected is not None and view.editor.selected != object_id:
            nodes = view.editor.nodes[view.editor.selected]
            pose, scale = view.editor.layout.poses[view.editor.selected], nodes.control.scale
            gizmo = np.array(
                [[pose.x + dx, pose.y + dy, nodes.lift] for dx in (-0.2 * scale, scale) for dy in (-0.2 * scale, scale)]
            )
            lo, hi = outline(gizmo)
            covered = covered or bool((lo <= pixel).all() and (pixel <= hi).all())
        if not covered:
            return object_id
    raise AssertionError(f"every one of {candidates} is hidden behind another object")


def drag_object(page, view, object_id: str, dx: float, dy: float) -> None:
    """Grab the object itself and slide it by (dx, dy) metres on the surface."""
    start = grab_point(view, object_id)
    pixels = to_pixels(page, view, np.array([start, start + np.array([dx, dy, 0.0])]))
    mouse_drag(page, pixels[0], pixels[1])


def drag_outcome(view, object_id: str, pose_before, camera_before) -> str:
    """After a drag of `object_id` began at `pose_before` and the reported `camera_before`:
    "moved" once the server has the drag (the object moved or is held), "missed" once the browser
    reports the camera turning instead (the grab landed beside the object, e.g. on a busy
    software-rendered page before a new mesh was drawn, and orbited the camera). Either shows in
    time, however slow the page: nothing is decided by a timeout."""

    def outcome() -> str | None:
        if view.editor.layout.poses.get(object_id) != pose_before or view.editor.nodes[object_id].grab_offset is not None:
            return "moved"
        camera = reported_camera(view)
        if camera.seq > camera_before.seq and not np.allclose(camera.position, camera_before.position, atol=1e-3):
            return "missed"
        return None

    return wait_until(outcome, what=f"the drag of {object_id} to arrive (or turn the camera)")


def drag_until(
    page,
    view,
    object_id: Callable[[], str],
    offset: Callable[[], tuple[float, float]],
    condition: Callable[[], object],
    what: str,
    attempts: int = 3,
) -> None:
    """drag_object, then wait for `condition`. While the software-rendered page is busy (a mesh
    placed a moment ago not yet drawn), the grab can land on the background and orbit the camera
    instead: then reset the view and drag again, from freshly computed positions. A drag that
    reached the object is only waited for, never repeated (a second drag from the old grab point
    would start beside the moved object)."""
    for attempt in range(1, attempts + 1):
        dragged = object_id()
        pose, camera = view.editor.layout.poses[dragged], reported_camera(view)
        drag_object(page, view, dragged, *offset())
        if drag_outcome(view, dragged, pose, camera) == "moved":
            wait_until(lambda: view.editor.nodes[dragged].grab_offset is None, what=f"the drag of {dragged} to end")
            wait_until(condition, what=what)
            return
        if attempt == attempts:
            raise AssertionError(f"{what}: every grab of {dragged} turned the camera instead")
        ui(page).get_by_role("button", name="Reset view").click()
        wait_until(lambda: camera_settled(view), what="the camera back at the framing view")


def select_object(page, view, object_id: str) -> None:
    pixel = to_pixels(page, view, grab_point(view, object_id)[None])[0]
    page.mouse.click(float(pixel[0]), float(pixel[1]))
    wait_until(lambda: view.editor.selected == object_id, what=f"{object_id} selected")


def yaw_ring_points(view, object_id: str, from_deg: float, to_deg: float, steps: int = 16) -> np.ndarray:
    """World points along the gizmo's yaw ring (drei PivotControls: a quarter arc of radius
    0.65 x scale from the local +x to +y axis, at the gizmo's height)."""
    nodes = view.editor.nodes[object_id]
    pose = view.editor.layout.poses[object_id]
    radius = 0.65 * nodes.control.scale
    angles = np.radians(np.linspace(from_deg, to_deg, steps)) + pose.yaw
    return np.stack([pose.x + radius * np.cos(angles), pose.y + radius * np.sin(angles), np.full(steps, nodes.lift)], axis=1)


def angle_difference(a: float, b: float) -> float:
    """How far apart two yaws are, radians in [0, pi]."""
    return abs(wrap_angle(a - b))


def turned_or_slid(view, object_id: str, before, degrees: float) -> str | None:
    """After a grab of the ring that reached the object (pose `before`, meant to turn it by
    `degrees`): "turned" once its yaw has changed by a quarter of that (at most 1 degree),
    "slid" once its body, grabbed instead, has been let go with the yaw as it was (moved, or not
    moved at all)."""
    now = view.editor.layout.poses[object_id]
    if angle_difference(now.yaw, before.yaw) > math.radians(min(1.0, abs(degrees) / 4)):
        return "turned"
    if view.editor.nodes[object_id].grab_offset is None and (
        now == before or math.hypot(now.x - before.x, now.y - before.y) > 1e-3
    ):
        return "slid"
    return None


def rotate_with_ring(page, view, object_id: str, degrees: float, attempts: int = 3) -> None:
    """Drag the yaw ring of the selected object along its arc by `degrees` (CCW positive). As in
    drag_until, a grab that turned the camera instead (a busy software-rendered page) is followed
    by Reset view and a fresh drag; so is one that slid the object instead of turning it (the ring
    not drawn yet when the pointer went down, so the object's body was grabbed), by the angle
    still missing, and one that turned it but stopped short of the angle (not within 4 degrees
    after 15 s), by what is left."""
    goal = view.editor.layout.poses[object_id].yaw + math.radians(degrees)
    for attempt in range(1, attempts + 1):
        pose, camera = view.editor.layout.poses[object_id], reported_camera(view)
        missing = math.degrees(wrap_angle(goal - pose.yaw))
        points = to_pixels(page, view, yaw_ring_points(view, object_id, 45.0, 45.0 + missing))
        page.mouse.move(float(points[0][0]), float(points[0][1]))
        page.mouse.down()
        for point in points[1:]:
            page.mouse.move(float(point[0]), float(point[1]))
            page.wait_for_timeout(30)
        page.mouse.up()
        outcome = drag_outcome(view, object_id, pose, camera)
        if outcome == "moved":
            outcome = wait_until(lambda p=pose: turned_or_slid(view, object_id, p, missing), what=f"{object_id} turned or let go")
            if outcome == "turned":
                try:  # a turn that stops short (pointer moves lost on a busy page) is dragged on
                    wait_until(
                        lambda: angle_difference(view.editor.layout.poses[object_id].yaw, goal) < math.radians(4), timeout=15
                    )
                    return
                except AssertionError:
                    outcome = "stopped short"
        if attempt == attempts:
            raise AssertionError(f"no grab of {object_id}'s ring turned it (the last one {outcome})")
        if outcome == "missed":
            ui(page).get_by_role("button", name="Reset view").click()
            wait_until(lambda: camera_settled(view), what="the camera back at the framing view")


def saved_on_server(view) -> bool:
    """The REST API holds exactly the arrangement the participant sees."""
    stored = {p["object"]: p for p in view.api.scene(view.editor.scene.id)["arrangement"]["placements"]}
    for p in view.editor.layout.placements():
        q = stored.get(p["object"], {"placed": False})
        if bool(q.get("placed", True)) != p["placed"]:
            return False
        if p["placed"] and max(abs(q["x"] - p["x"]), abs(q["y"] - p["y"]), abs(q["yaw"] - p["yaw"])) > 1e-9:
            return False
    return True


# --- what the side panel leaves of the 3D view -------------------------------------------------

# In the 3D app's frame: the scene canvas's box, the side panel's box (the outermost element holding
# the panel's `label` button that does not also hold the canvas: viser's docked region, floating
# window or bottom sheet) and the frame's size, CSS pixels of the frame.
VIEW_BOXES_JS = """(label) => {
  const box = (el) => { const r = el.getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; };
  const canvases = Array.from(document.querySelectorAll('canvas'));
  const scene = canvases.reduce((best, c) => (!best || c.width * c.height > best.width * best.height ? c : best), null);
  const button = Array.from(document.querySelectorAll('button'))
    .find((b) => b.innerText.trim() === label && b.offsetParent !== null);
  let panel = button || null;
  while (panel && panel.parentElement && !panel.parentElement.contains(scene)) panel = panel.parentElement;
  return { canvas: scene && box(scene), panel: panel && box(panel), frame: [0, 0, window.innerWidth, window.innerHeight] };
}"""


@dataclass(frozen=True)
class ViewBoxes:
    """Page-coordinate boxes (x, y, width, height; CSS pixels) of the 3D app's frame, its scene
    canvas and its side panel."""

    frame: tuple[float, float, float, float]
    canvas: tuple[float, float, float, float]
    panel: tuple[float, float, float, float] | None

    @staticmethod
    def _overlap(a, b) -> tuple[float, float, float, float]:
        x0, y0 = max(a[0], b[0]), max(a[1], b[1])
        x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
        return (x0, y0, max(x1 - x0, 0.0), max(y1 - y0, 0.0))

    @property
    def uncovered_share(self) -> float:
        """The share of the frame where the 3D scene shows: the canvas inside the frame, less
        the part under the panel."""
        shown = self._overlap(self.canvas, self.frame)
        hidden = self._overlap(shown, self.panel) if self.panel else (0, 0, 0, 0)
        return (shown[2] * shown[3] - hidden[2] * hidden[3]) / (self.frame[2] * self.frame[3])

    def uncovered(self, point) -> bool:
        """The page point is on the scene canvas, inside the frame and not under the panel."""

        def inside(box) -> bool:
            return box[0] <= point[0] <= box[0] + box[2] and box[1] <= point[1] <= box[1] + box[3]

        return inside(self.canvas) and inside(self.frame) and not (self.panel and inside(self.panel))


def view_boxes(page, panel_button: str = "Reset view") -> ViewBoxes:
    frame = wait_until(
        lambda: page.main_frame.child_frames[0] if page.main_frame.child_frames else None, what="the 3D app's frame"
    )
    found = wait_until(
        lambda: (lambda b: b if b["canvas"] and b["panel"] else None)(frame.evaluate(VIEW_BOXES_JS, panel_button)),
        what="the scene canvas and the side panel",
    )
    origin = page.locator("#simulator").bounding_box()

    def moved(box):
        return (box[0] + origin["x"], box[1] + origin["y"], box[2], box[3])

    return ViewBoxes(moved(found["frame"]), moved(found["canvas"]), moved(found["panel"]))


def object_corners_in_pixels(page, view, object_id: str) -> np.ndarray:
    """Page coordinates of the 8 corners of a placed object's bounding box."""
    return to_pixels(page, view, _box_corners(view, object_id))


# --- touch -------------------------------------------------------------------------------------


def touch_drag(page, start: np.ndarray, end: np.ndarray, steps: int = 15) -> None:
    """One finger on the screen, moved in small steps and lifted (page coordinates, CSS pixels)."""
    touch_gesture(page, [(start, end)], steps)


def touch_gesture(page, fingers: list[tuple[np.ndarray, np.ndarray]], steps: int = 15) -> None:
    """Fingers put down at once, each moved in a straight line from its start to its end in small
    steps, then lifted (Chromium's touch input through the DevTools protocol: Playwright's
    touchscreen only taps). Page coordinates, CSS pixels."""
    cdp = page.context.new_cdp_session(page)

    def touch(kind: str, t: float | None) -> None:
        points = (
            []
            if t is None
            else [
                {"x": float(a[0] + t * (b[0] - a[0])), "y": float(a[1] + t * (b[1] - a[1])), "id": i}
                for i, (a, b) in enumerate(fingers)
            ]
        )
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    try:
        touch("touchStart", 0.0)
        for t in np.linspace(0, 1, steps)[1:]:
            touch("touchMove", float(t))
            page.wait_for_timeout(30)  # pacing of a human gesture, not a wait for a condition
        touch("touchEnd", None)
    finally:
        cdp.detach()
