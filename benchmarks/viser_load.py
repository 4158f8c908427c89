"""Simulated participants that speak viser's websocket protocol, so hundreds of them run from one
process without browsers (asyncio + `websockets`).

Each `ViserTab` does what the browser's viser client does on the wire (viser 1.1, read from its
client source): it opens the websocket with the `viser-v<version>` subprotocol and the study's
hand-off ticket in the URL (server/links.py `viser_link`), reports a camera
(`ViewerCameraMessage`, which is what makes viser call `on_client_connect`) and again whenever
the server moves the camera, answers localStorage requests, and mirrors what the server sends
(zstd-compressed msgpack windows: GUI elements by uuid, scene nodes by name with their owner,
save status). Gestures are the browser's messages: a button click is
`GuiUpdateMessage{value: true}`, dragging an object is a stream of `SceneNodeDragMessage`
(start, updates every 50 ms as viser's client throttles them, end), turning the yaw ring is
`TransformControlsDragStart` / `TransformControlsUpdate` (pose) / `TransformControlsDragEnd`.

    python -m benchmarks.viser_load --api http://127.0.0.1:8000 --study demo --participants 200

enrols that many participants through the landing page's routes (consent, hand-off ticket),
connects them all, places every object and keeps moving them about, and prints move-to-saved
latencies (`benchmarks/bench_ui_capacity.py` measures capacity with it).
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import queue
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import unquote

import httpx
import msgspec
import numpy as np
import viser
import websockets
import zstandard

from server.ui.geometry import project_to_pixels, wxyz_to_yaw, yaw_to_wxyz
from server.ui.panel import STATUS_TEXT
from server.ui.stage import OBJECTS_ROOT
from server.ui.viser_compat import ConnectionLimits

SUBPROTOCOL = f"viser-v{viser.__version__}"
CANVAS = (1036, 768)  # the 3D canvas of a 1366 x 768 window with the 330 px side panel docked
# The 3D app cuts the oldest of more than this many tabs of one address still being admitted
# (server/ui/viser_compat.py ConnectionGuard): open at most this many at once.
OPENING_AT_ONCE = ConnectionLimits().per_address
DRAG_INTERVAL = 0.05  # viser's client sends drag and gizmo updates at most every 50 ms
SAVED, SAVING = STATUS_TEXT["saved"], STATUS_TEXT["saving"]  # the side panel's save status
FINISHED = "**Thank you — all your arrangements are stored.**"  # the panel once the server confirmed finish


def decode_window(raw: bytes) -> list[dict]:
    """One server -> client frame: [u64 size][u64 compressed size][zstd msgpack][binary buffers]."""
    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


def look_at_wxyz(position: np.ndarray, look_at: np.ndarray, up: np.ndarray) -> tuple[float, ...]:
    """The camera orientation a browser reports (OpenCV convention: +z forward, +y down)."""
    forward = look_at - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)
    return tuple(float(v) for v in viser.transforms.SO3.from_matrix(rotation).wxyz)


@dataclass
class Camera:
    position: np.ndarray = field(default_factory=lambda: np.array([3.0, 3.0, 3.0]))
    look_at: np.ndarray = field(default_factory=lambda: np.zeros(3))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    fov: float = 1.3
    _oriented: tuple[tuple[float, ...], np.ndarray] | None = field(default=None, init=False, repr=False)

    def message(self) -> dict:
        return {
            "type": "ViewerCameraMessage",
            "wxyz": look_at_wxyz(self.position, self.look_at, self.up),
            "position": tuple(map(float, self.position)),
            "fov": self.fov,
            "near": 0.01,
            "far": 1000.0,
            "image_width": CANVAS[0],
            "image_height": CANVAS[1],
            "look_at": tuple(map(float, self.look_at)),
            "up_direction": tuple(map(float, self.up)),
        }

    def to_screen(self, point: np.ndarray) -> tuple[float, float]:
        pixel = project_to_pixels(point[None], self.wxyz(), self.position, self.fov, *CANVAS)[0]
        return float(pixel[0]), float(pixel[1])

    def wxyz(self) -> np.ndarray:
        """The orientation, worked out once per camera pose (every drag message needs it, and
        hundreds of tabs share this process)."""
        pose = (*self.position, *self.look_at, *self.up)
        if self._oriented is None or self._oriented[0] != pose:
            self._oriented = (pose, np.asarray(look_at_wxyz(self.position, self.look_at, self.up)))
        return self._oriented[1]


@dataclass
class Node:
    owner: str
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    visible: bool = True
    moved_at: float = 0.0  # when the server last moved it (monotonic)


class ViserTab:
    """One participant's browser tab on the wire, and the state the server has sent it."""

    def __init__(self, ws_url: str) -> None:
        self.ws_url = ws_url
        self.gui: dict[str, dict[str, Any]] = {}
        self.nodes: dict[str, Node] = {}
        self.camera = Camera()
        self.local_storage: dict[str, str] = {}
        self.status_log: list[tuple[float, str]] = []  # (monotonic time, save status) as received
        self.modal_titles: list[str] = []
        self._ws: websockets.ClientConnection | None = None
        self._reader: asyncio.Task | None = None
        self._changed = asyncio.Event()
        self.closed_reason: str | None = None

    # --- the connection -------------------------------------------------------------------------

    async def connect(self) -> None:
        self._ws = await websockets.connect(
            self.ws_url, subprotocols=[SUBPROTOCOL], max_size=None, compression=None, open_timeout=60, ping_interval=None
        )
        self._reader = asyncio.create_task(self._read())
        await self.send(self.camera.message())

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)

    async def send(self, message: dict) -> None:
        assert self._ws is not None
        await self._ws.send(msgspec.msgpack.encode(message))

    async def _read(self) -> None:
        assert self._ws is not None
        try:
            async for raw in self._ws:
                replies = [reply for message in decode_window(raw) if (reply := self._apply(message))]
                for reply in replies:
                    await self.send(reply)
                self._changed.set()
        except websockets.ConnectionClosed as closed:
            self.closed_reason = str(closed)
        except Exception as error:  # a message this mirror cannot read: end the tab loudly
            self.closed_reason = f"unreadable message: {error!r}"
            raise
        finally:
            self.closed_reason = self.closed_reason or "closed"
            self._changed.set()

    def _apply(self, m: dict) -> dict | None:
        """Mirror one server message; returns the browser's reply, if it sends one."""
        kind = m["type"]
        if kind == "GuiUpdateMessage":
            element = self.gui.get(m["uuid"])
            if element is not None:
                element.update(m["updates"])
                self._note_status(m["updates"].get("_markdown"))
        elif kind.startswith("Gui") and "props" in m and "uuid" in m:
            self.gui[m["uuid"]] = {"kind": kind, "value": m.get("value"), **m["props"]}
            self._note_status(m["props"].get("_markdown"))
        elif kind == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif kind == "ResetGuiMessage":
            self.gui.clear()
        elif kind == "GuiModalMessage":
            self.modal_titles.append(m["title"])
        elif "props" in m and "name" in m and "owner" in m:
            self.nodes[m["name"]] = Node(m["owner"])
        elif kind == "RemoveSceneNodeMessage":
            for name in [n for n in self.nodes if n == m["name"] or n.startswith(m["name"] + "/")]:
                del self.nodes[name]
        elif kind in ("SetPositionMessage", "SetOrientationMessage", "SetSceneNodeVisibilityMessage"):
            node = self.nodes.get(m["name"])
            if node is not None:
                if kind == "SetPositionMessage":
                    node.position, node.moved_at = np.asarray(m["position"], dtype=float), time.monotonic()
                elif kind == "SetOrientationMessage":
                    node.wxyz = np.asarray(m["wxyz"], dtype=float)
                else:
                    node.visible = bool(m["visible"])
        elif kind.startswith("SetCamera"):
            return self._camera_moved(kind, m)
        elif kind == "LocalStorageSetItemMessage":
            self.local_storage[m["key"]] = m["value"]
        elif kind == "LocalStorageRemoveItemMessage":
            self.local_storage.pop(m["key"], None)
        elif kind == "LocalStorageGetItemRequestMessage":
            return {
                "type": "LocalStorageGetItemResponseMessage",
                "value": self.local_storage.get(m["key"]),
                "error": None,
                "request_uuid": m["request_uuid"],
            }
        return None

    def _camera_moved(self, kind: str, m: dict) -> dict:
        if kind == "SetCameraPositionMessage":
            self.camera.position = np.asarray(m["position"], dtype=float)
        elif kind == "SetCameraLookAtMessage":
            self.camera.look_at = np.asarray(m["look_at"], dtype=float)
        elif kind == "SetCameraUpDirectionMessage":
            self.camera.up = np.asarray(m["position"], dtype=float)
        elif kind == "SetCameraFovMessage":
            self.camera.fov = float(m["fov"])
        return self.camera.message()

    def _note_status(self, markdown: str | None) -> None:
        if markdown in (SAVED, SAVING):
            self.status_log.append((time.monotonic(), markdown))

    async def until(self, condition: Callable[[], Any], timeout: float = 60.0, what: str = "") -> Any:
        """Wait for a condition on the mirrored state (re-checked after every frame received)."""
        deadline = time.monotonic() + timeout
        while True:
            value = condition()
            if value:
                return value
            if self.closed_reason is not None:
                raise ConnectionError(f"connection closed ({self.closed_reason}) waiting for {what or condition}")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what or condition}")
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except TimeoutError:
                pass

    # --- what the participant sees --------------------------------------------------------------

    def button(self, label: str) -> dict | None:
        """The visible button of this label (as a person finds it on the panel)."""
        for uuid, element in self.gui.items():
            if element["kind"] == "GuiButtonMessage" and element.get("label") == label and element.get("visible", True):
                return {"uuid": uuid, **element}
        return None

    def scene_number(self) -> int | None:
        """Which scene the panel's header shows ("**Scene 2 of 4** · ..."), None before the first."""
        for e in self.gui.values():
            text = str(e.get("_markdown") or "")
            if e["kind"] == "GuiMarkdownMessage" and text.startswith("**Scene "):
                return int(text.split()[1])
        return None

    def markdown_shown(self, text: str) -> bool:
        return any(e.get("_markdown") == text for e in self.gui.values() if e["kind"] == "GuiMarkdownMessage")

    def inventory(self) -> list[str]:
        """Labels of the objects still in the list (buttons 'Put the ... on the ...')."""
        return [
            e["label"]
            for e in self.gui.values()
            if e["kind"] == "GuiButtonMessage" and e.get("visible", True) and str(e.get("hint") or "").startswith("Put the ")
        ]

    def object_ids(self) -> list[str]:
        return [name.split("/")[2] for name in self.nodes if name.count("/") == 2 and name.startswith(OBJECTS_ROOT + "/")]

    def pose(self, object_id: str) -> tuple[float, float, float]:
        """(x, y, yaw) of an object's gizmo frame, as last sent by the server."""
        node = self.nodes[f"{OBJECTS_ROOT}/{object_id}"]
        return float(node.position[0]), float(node.position[1]), wxyz_to_yaw(node.wxyz)

    def placed(self, object_id: str) -> bool:
        node = self.nodes.get(f"{OBJECTS_ROOT}/{object_id}")
        return node is not None and node.visible

    @property
    def all_saved(self) -> bool:
        return not self.status_log or self.status_log[-1][1] == SAVED

    # --- gestures -------------------------------------------------------------------------------

    async def click(self, label: str, timeout: float = 60.0) -> None:
        """Click a button once it is visible and enabled."""
        found = await self.until(
            lambda: (b := self.button(label)) and not b.get("disabled") and b, timeout, f"an enabled button {label!r}"
        )
        await self.send({"type": "GuiUpdateMessage", "uuid": found["uuid"], "updates": {"value": True}})

    async def drag_object(self, object_id: str, x: float, y: float, steps: int = 8) -> None:
        """Grab the object on its upper body and slide the pointer to (x, y): start, `steps`
        updates 50 ms apart, end, as viser's client sends a mouse drag."""
        name = f"{OBJECTS_ROOT}/{object_id}"
        node = self.nodes[name]
        mesh = self.nodes[f"{name}/mesh"]
        height = -float(mesh.position[2])  # the mesh hangs below the gizmo frame by the object's height + lift
        grab = np.array([node.position[0], node.position[1], 0.6 * height])
        target = np.array([x, y, grab[2]])
        for i, phase in enumerate(["start"] + ["update"] * steps + ["end"]):
            t = min(i, steps) / steps
            point = grab + t * (target - grab)
            position, screen = tuple(map(float, point)), self.camera.to_screen(point)
            await self.send(
                {
                    "type": "SceneNodeDragMessage",
                    "phase": phase,
                    "name": f"{name}/mesh",
                    "instance_index": None,
                    "start_position": position,
                    "start_screen_pos": screen,
                    "end_position": position,
                    "end_screen_pos": screen,
                    "button": "left",
                    "modifier": None,
                    "owner": mesh.owner,
                }
            )
            if phase != "end":
                await asyncio.sleep(DRAG_INTERVAL)  # the pointer's pace (viser's client throttle)

    async def turn_ring(self, object_id: str, degrees: float, steps: int = 8) -> None:
        """Drag the selected object's yaw ring by `degrees` (counter-clockwise positive): a stream
        of gizmo poses, as the browser's transform controls send them."""
        name = f"{OBJECTS_ROOT}/{object_id}"
        node = self.nodes[name]
        owner, position, start_yaw = node.owner, tuple(map(float, node.position)), wxyz_to_yaw(node.wxyz)
        await self.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": owner})
        for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
            await asyncio.sleep(DRAG_INTERVAL)
            wxyz = tuple(float(v) for v in yaw_to_wxyz(start_yaw + np.radians(degrees) * t))
            await self.send(
                {"type": "TransformControlsUpdateMessage", "name": name, "wxyz": wxyz, "position": position, "owner": owner}
            )
            node.wxyz = np.asarray(wxyz)  # the browser's gizmo holds its own pose (viser echoes none back)
        await self.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": owner})

    async def saved_after(self, object_id: str, xy: tuple[float, float], timeout: float = 60.0) -> float:
        """Wait until the server shows the object at `xy` (the echo of the drag's last update)
        and then the panel says "saved"; returns when that "saved" arrived. viser coalesces a
        GUI element's updates within one send window, so a quick save may arrive as "saved"
        alone, never "Saving…": the first "saved" after the echo is the one that stored it."""
        node = self.nodes[f"{OBJECTS_ROOT}/{object_id}"]
        await self.until(lambda: np.allclose(node.position[:2], xy, atol=1e-6), timeout, f"{object_id} shown at {xy}")
        shown = node.moved_at
        return await self.until(
            lambda: next((t for t, status in self.status_log if t >= shown and status == SAVED), None),
            timeout,
            "the panel to say the change is saved",
        )


# --- a participant, from the study link on --------------------------------------------------------


def enrol(http: httpx.Client, study: str) -> str:
    """What the landing page does after "I agree": enrol, then swap the token for a one-time
    3D-app URL. Returns the websocket URL (with its hand-off ticket) the frame page opens."""
    answer = http.post(f"/api/studies/{study}/enrol", json={"consent": True})
    answer.raise_for_status()
    token = answer.json()["token"]
    handoff = http.post(f"/study/{study}/handoff", headers={"Authorization": f"Bearer {token}"})
    handoff.raise_for_status()
    return websocket_url(handoff.json()["url"])


def websocket_url(frame_url: str) -> str:
    """The websocket URL inside a frame-page link (`/study/s/3d#<viser URL with ?websocket=...>`)."""
    viser_url = unquote(frame_url.split("#", 1)[1])
    return unquote(viser_url.split("websocket=", 1)[1])


async def open_scene(tab: ViserTab, timeout: float = 120.0) -> None:
    """Open the tab and wait until its scene and side panel are there."""
    await tab.connect()
    await tab.until(tab.scene_number, timeout, "the first scene")


async def next_scene(tab: ViserTab, timeout: float = 60.0) -> bool:
    """Click "Next scene" (True once the next scene is shown) or "Finish" (True once the server
    confirmed that everything is stored)."""
    number = tab.scene_number()
    if tab.button("Finish"):
        await tab.click("Finish", timeout)
        return await tab.until(lambda: tab.markdown_shown(FINISHED), timeout, "the finish page")
    await tab.click("Next scene", timeout)
    return await tab.until(lambda: (tab.scene_number() or 0) > (number or 0), timeout, "the next scene")


async def place_all(tab: ViserTab, timeout: float = 60.0) -> None:
    """Click every object in the list, one after another (each waits for the previous one)."""
    while labels := tab.inventory():
        await tab.click(labels[0], timeout)
        await tab.until(lambda n=len(labels): len(tab.inventory()) < n, timeout, f"{labels[0]} placed")


@dataclass
class Moves:
    """Move-to-saved latencies (s): from a drag's last message to the panel's "saved"."""

    latencies: list[float] = field(default_factory=list)
    failures: int = 0


async def keep_moving(
    tab: ViserTab, surface: tuple[float, float], until: float, moves: Moves, think: float, rng: random.Random
) -> None:
    """A participant's working pace: a pause, then a drag of a random object to a random spot."""
    half_w, half_d = surface[0] / 4, surface[1] / 4  # the middle of the surface: no edge stops a drag
    while time.monotonic() < until:
        await asyncio.sleep(think * rng.uniform(0.5, 1.5))
        try:
            await tab.until(lambda: tab.all_saved, 30, "the previous change saved")
            object_id = rng.choice(tab.object_ids())
            target = (rng.uniform(-half_w, half_w), rng.uniform(-half_d, half_d))
            await tab.drag_object(object_id, *target)
            sent = time.monotonic()
            moves.latencies.append(await tab.saved_after(object_id, target, timeout=30) - sent)
        except (TimeoutError, ConnectionError):
            moves.failures += 1


async def open_all(ws_urls: list[str], at_once: int = OPENING_AT_ONCE) -> list[ViserTab]:
    """Open every tab (`at_once` at a time) and place every object of its first scene."""
    tabs = [ViserTab(url) for url in ws_urls]
    gate = asyncio.Semaphore(at_once)

    async def start(tab: ViserTab) -> None:
        async with gate:
            await open_scene(tab)
        await place_all(tab)

    await asyncio.gather(*(start(tab) for tab in tabs))
    return tabs


async def move_all(tabs: list[ViserTab], surface: tuple[float, float], seconds: float, think: float, seed: int = 0) -> Moves:
    """Every tab keeps moving objects for `seconds`."""
    moves = Moves()
    until = time.monotonic() + seconds
    await asyncio.gather(
        *(keep_moving(tab, surface, until, moves, think, random.Random(f"{seed}-{i}")) for i, tab in enumerate(tabs))
    )
    return moves


@dataclass
class Played:
    """One level played: move-to-saved latencies, how long opening every tab took, and when the
    moving window started and ended (monotonic, which every process on this machine shares)."""

    moves: Moves
    connect_seconds: float
    connected_at: float
    ended_at: float


async def play(
    ws_urls: list[str],
    surface: tuple[float, float],
    seconds: float,
    think: float,
    on_connected: Callable[[], None] = lambda: None,
) -> Played:
    """Open every tab, then keep moving for `seconds`, then close them."""
    opening = time.monotonic()
    tabs = await open_all(ws_urls)
    on_connected()
    connected = time.monotonic()
    moves = await move_all(tabs, surface, seconds, think)
    ended = time.monotonic()
    await asyncio.gather(*(tab.close() for tab in tabs))
    return Played(moves, connected - opening, connected, ended)


def play_in_processes(
    ws_urls: list[str],
    surface: tuple[float, float],
    seconds: float,
    think: float,
    processes: int,
    on_connected: Callable[[], None] = lambda: None,
    on_ended: Callable[[], None] = lambda: None,
) -> Played:
    """`play` with the tabs shared out over `processes` processes, so that no one Python process
    decodes every participant's frames. They all connect first, then move for the same window;
    `on_connected` / `on_ended` run in this process at the window's start and end. A shard that
    fails breaks the barriers, and its error is raised here."""

    context = multiprocessing.get_context("spawn")  # no copy of the caller's threads or sockets
    start, end = context.Barrier(processes + 1), context.Barrier(processes + 1)
    results = context.Queue()
    # The 3D app cuts the oldest of too many tabs of one address still being admitted: the shards
    # share the allowance.
    opening = max(1, OPENING_AT_ONCE // processes)
    workers = [
        context.Process(
            target=_play_shard,
            daemon=True,
            args=(ws_urls[i::processes], surface, seconds, think, i, opening, start, end, results),
        )
        for i in range(processes)
    ]
    for worker in workers:
        worker.start()
    try:
        try:
            start.wait(timeout=600)  # every tab of every shard open, its objects placed
            on_connected()
            connected = time.monotonic()
            end.wait(timeout=seconds + 120)
            ended = time.monotonic()
            on_ended()
        except threading.BrokenBarrierError:
            errors = [answer for answer in _drain(results) if isinstance(answer, str)]
            raise RuntimeError(f"a load generator process failed: {errors or 'no answer'}") from None
        moves, connect_seconds = Moves(), 0.0
        for _ in workers:
            answer = results.get(timeout=120)
            if isinstance(answer, str):
                raise RuntimeError(f"a load generator process failed: {answer}")
            latencies, failures, opened_in = answer
            moves.latencies += latencies
            moves.failures += failures
            connect_seconds = max(connect_seconds, opened_in)
    finally:
        start.abort()
        end.abort()
        for worker in workers:
            worker.join(timeout=30)
            if worker.is_alive():
                worker.kill()
    return Played(moves, connect_seconds, connected, ended)


def _drain(results: Any) -> list[Any]:
    answers = []
    while True:
        try:
            answers.append(results.get(timeout=1))
        except queue.Empty:
            return answers


def _play_shard(
    ws_urls: list[str],
    surface: tuple[float, float],
    seconds: float,
    think: float,
    seed: int,
    opening: int,
    start: Any,
    end: Any,
    results: Any,
) -> None:
    """One load generator process (play_in_processes): its tabs, between the shared barriers."""

    async def run() -> tuple[Moves, float]:
        loop = asyncio.get_running_loop()
        began = time.monotonic()
        tabs = await open_all(ws_urls, opening)
        opened_in = time.monotonic() - began
        await loop.run_in_executor(None, start.wait)
        moves = await move_all(tabs, surface, seconds, think, seed=seed)
        await loop.run_in_executor(None, end.wait)
        await asyncio.gather(*(tab.close() for tab in tabs))
        return moves, opened_in

    try:
        moves, opened_in = asyncio.run(run())
    except BaseException as error:
        results.put(f"{type(error).__name__}: {error}")
        start.abort()
        end.abort()
        raise
    results.put((moves.latencies, moves.failures, opened_in))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--api", required=True, help="the REST server (landing pages), e.g. http://127.0.0.1:8000")
    parser.add_argument("--study", required=True)
    parser.add_argument("--participants", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=30.0, help="how long they keep moving objects")
    parser.add_argument("--think", type=float, default=2.0, help="mean pause between two drags (s)")
    parser.add_argument("--surface", type=float, nargs=2, default=(1.0, 0.6), metavar=("WIDTH", "DEPTH"))
    args = parser.parse_args()
    with httpx.Client(base_url=args.api, timeout=30) as http:
        urls = [enrol(http, args.study) for _ in range(args.participants)]

    async def run() -> Moves:
        tabs = await open_all(urls)
        moves = await move_all(tabs, tuple(args.surface), args.seconds, args.think)
        await asyncio.gather(*(tab.close() for tab in tabs))
        return moves

    moves = asyncio.run(run())
    lat = np.array(moves.latencies) * 1000
    print(
        f"{args.participants} participants, {len(lat)} moves, {moves.failures} failed: move-to-saved "
        f"p50 {np.percentile(lat, 50):.0f} ms, p99 {np.percentile(lat, 99):.0f} ms"
    )


if __name__ == "__main__":
    main()
