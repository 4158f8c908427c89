"""The participant's 3D view (viser). One ParticipantView per connected browser tab; each builds
its own scene and GUI through `client.scene` / `client.gui`, so nothing is shared between
participants. All data goes through the participant REST API (server/ui/api_client.py).

How a tab learns who it is (see docs/running-a-study.md, "3. Send the links"):
1. the landing page opens this app with a one-time ticket in the websocket URL; the ticket is
   redeemed for the participant token, which is then kept in this origin's localStorage;
2. a reload (same URL, ticket already used) or a later visit reads the token from localStorage.
"""

from __future__ import annotations

import html
import json
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import viser

from server.ui import chrome, viser_compat
from server.ui.api_client import (
    ApiRejected,
    ApiUnavailable,
    ParticipantApi,
    make_http_client,
    redeem_handoff,
    retry_delay,
)
from server.ui.geometry import Pose, ray_plane_z, translation_limits, wxyz_to_yaw, yaw_to_wxyz
from server.ui.pages import HANDOFF_PARAM
from server.ui.look import OVERLAP_COLOUR, SELECTION_COLOUR, footprint_marker, surface_word
from server.ui.session import Arrangement, Autosaver, SaveStatus
from server.ui.stage import OBJECTS_ROOT, add_object, add_room, frame_camera
from sim_scenes.schema import Scene

SESSION_KEY = "tidysim-session"  # localStorage key (viser shows it as viser-user:tidysim-session)
BRAND = (46, 125, 96)
GIZMO_LIFT = 0.012  # gizmo sits just above the object's top so the mesh does not hide it

STATUS_TEXT: dict[SaveStatus, str] = {
    "saved": "✓ All changes saved",
    "saving": "Saving…",
    "reconnecting": "**⚠ Connection to the study server lost — reconnecting.** Keep going: nothing is lost.",
    "stopped": "⚠ This scene can no longer be changed.",
}


@dataclass
class Identity:
    study: str
    token: str


@dataclass
class ObjectNodes:
    """Scene nodes of one object: the gizmo frame (parent) and what hangs below it."""

    control: viser.TransformControlsHandle
    mesh: viser.GlbHandle
    overlap: viser.ImageHandle
    selection: viser.ImageHandle
    lift: float
    grab_offset: np.ndarray | None = None
    grab_height: float = 0.0


class ClientHandler(Protocol):
    """A front end sharing this viser server (see StudyUi.add_client_handler)."""

    def claims(self, client: viser.ClientHandle) -> bool:
        """Called when a tab connects (on viser's thread pool): True = this handler drives it."""

    def disconnected(self, client: viser.ClientHandle) -> None:
        """A tab this handler claimed has gone (closed, reloaded, network lost)."""


class StudyUi:
    """The viser server and the registry of participant views."""

    def __init__(self, server: viser.ViserServer, api_base_url: str, landing_base_url: str,
                 limits: viser_compat.ConnectionLimits | None = None) -> None:
        self.server = server
        self.http = make_http_client(api_base_url)
        # Tabs start on threads of their own, never on viser's pool: a start waits for the REST
        # API (and retries while it is down), and viser's pool also serves every click.
        self.starts = ThreadPoolExecutor(max_workers=32, thread_name_prefix="tidysim-view-start")
        self.guard = viser_compat.ConnectionGuard(server, limits or viser_compat.ConnectionLimits())
        self.landing_base_url = landing_base_url.rstrip("/")
        self._lock = threading.Lock()
        self.views: dict[int, ParticipantView] = {}
        self._by_participant: dict[str, ParticipantView] = {}
        self.client_handlers: list[ClientHandler] = []
        self._handled: dict[int, ClientHandler] = {}
        server.gui.configure_theme(brand_color=BRAND, show_logo=False, show_share_button=False)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def add_client_handler(self, handler: ClientHandler) -> None:
        """Let another front end (e.g. server/ui/rating.py) take over the tabs it recognises
        (typically by its own websocket query parameter, see viser_compat.websocket_query_param);
        every other tab is a participant's."""
        self.client_handlers.append(handler)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        for handler in self.client_handlers:
            if handler.claims(client):
                with self._lock:
                    self._handled[client.client_id] = handler
                return
        view = ParticipantView(self, client)
        with self._lock:
            self.views[client.client_id] = view
        self.starts.submit(view.start)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            handler = self._handled.pop(client.client_id, None)
        if handler is not None:
            handler.disconnected(client)
            return
        with self._lock:
            view = self.views.pop(client.client_id, None)
            if view is not None and view.participant_id and self._by_participant.get(view.participant_id) is view:
                del self._by_participant[view.participant_id]
        if view is not None:
            view.close(flush=True)

    def claim(self, participant_id: str, view: ParticipantView) -> None:
        """A participant works in one tab at a time: the newest tab takes over (after the older
        one has saved), so two tabs never write competing drafts."""
        with self._lock:
            previous = self._by_participant.get(participant_id)
            self._by_participant[participant_id] = view
        if previous is not None and previous is not view:
            previous.close(flush=True)
            previous.deactivate()

    def landing_url(self, study: str) -> str:
        return f"{self.landing_base_url}/study/{study}"

    def stop(self) -> None:
        for view in list(self.views.values()):
            view.close(flush=True)
        self.starts.shutdown(wait=False, cancel_futures=True)
        self.http.close()


@dataclass
class Gui:
    header: viser.GuiMarkdownHandle
    progress: viser.GuiProgressBarHandle
    status: viser.GuiMarkdownHandle
    overlap: viser.GuiMarkdownHandle
    edge: viser.GuiMarkdownHandle
    inventory_note: viser.GuiMarkdownHandle
    select_next: viser.GuiButtonHandle
    inventory_buttons: dict[str, viser.GuiButtonHandle] = field(default_factory=dict)
    selected_note: viser.GuiMarkdownHandle | None = None
    selection_buttons: list = field(default_factory=list)
    next_button: viser.GuiButtonHandle | None = None
    per_scene: list = field(default_factory=list)


class ParticipantView:
    """One browser tab of one participant."""

    def __init__(self, ui: StudyUi, client: viser.ClientHandle) -> None:
        self.ui, self.client = ui, client
        self.lock = threading.RLock()  # viser runs callbacks on a thread pool
        self.api: ParticipantApi | None = None
        self.identity: Identity | None = None
        self.participant_id: str | None = None
        self.scene: Scene | None = None
        self.arrangement: Arrangement | None = None
        self.autosaver: Autosaver | None = None
        self.nodes: dict[str, ObjectNodes] = {}
        self.selected: str | None = None
        self.gui: Gui | None = None
        self.position = 0
        self.total = 0
        self.closed = False
        self.messages = chrome.MessageBox(client)
        self._framed: tuple[float, np.ndarray] | None = None

    # --- start-up -------------------------------------------------------------------------------

    def start(self) -> None:
        """Identify the tab: a one-time ticket in its websocket URL, else (a reload) the token kept
        in the browser's localStorage, asked for without waiting: a browser that never answers
        holds no thread and is closed by the connection guard."""
        self.client.gui.configure_theme(brand_color=BRAND, show_logo=False, show_share_button=False)
        self.client.camera.on_update(self._on_camera)
        handoff_value = viser_compat.websocket_query_param(self.ui.server, self.client, HANDOFF_PARAM)
        if handoff_value:
            _, _, ticket = handoff_value.partition(".")
            handoff = self._call_until_reachable(lambda: redeem_handoff(self.ui.http, "participant", ticket))
            if handoff is not None:
                self.ui.guard.admit(self.client)
                self.client.local_storage.set_item(
                    SESSION_KEY, json.dumps({"study": handoff.study, "token": handoff.token})
                )
                self._begin(Identity(handoff.study, handoff.token))
                return
        viser_compat.request_local_storage(
            self.client, SESSION_KEY, lambda stored: self.ui.starts.submit(self._begin, stored_identity(stored))
        )

    def _begin(self, identity: Identity | None) -> None:
        if self.closed:
            return
        self.identity = identity
        if identity is None:
            self.show_message(
                "Please open your study link",
                "This page is opened from the study link you were given. Please use that link.",
            )
            return
        self.api = ParticipantApi(self.ui.http, identity.token)
        me = self._call_until_reachable(self.api.me, on_rejected=self._token_rejected)
        if me is None:
            return
        self.ui.guard.admit(self.client)
        self.participant_id = me["participant_id"]
        self.ui.claim(self.participant_id, self)
        if me.get("state") == "finished":
            self._finish()
        else:
            self._load_next_scene()

    def _token_rejected(self, error: ApiRejected) -> None:
        self.client.local_storage.remove_item(SESSION_KEY)
        study = self.identity.study if self.identity else ""
        self.show_message(
            "This link is no longer valid",
            f"We could not find your session. Please open your study link again: "
            f"[{self.ui.landing_url(study)}]({self.ui.landing_url(study)})",
        )

    def _call_until_reachable(self, call: Callable[[], dict],
                              on_rejected: Callable[[ApiRejected], None] | None = None) -> dict | None:
        """Call the API, telling the participant while it is unreachable and retrying."""
        attempt = 0
        waiting = False
        while not self.closed:
            try:
                answer = call()
            except ApiUnavailable:
                if not waiting:
                    waiting = True
                    self.show_message("Reconnecting…",
                                      "The study server is not reachable right now. Retrying — nothing is lost.")
                self._set_status("reconnecting")
                threading.Event().wait(retry_delay(attempt))
                attempt += 1
                continue
            except ApiRejected as error:
                if waiting:
                    self.messages.close()
                if on_rejected is None:
                    raise
                on_rejected(error)
                return None
            if waiting:
                self.messages.close()
                self._set_status("saved")
            return answer
        return None

    # --- scenes ---------------------------------------------------------------------------------

    def _load_next_scene(self) -> None:
        assert self.api is not None
        payload = self._call_until_reachable(self.api.next_scene, on_rejected=self._token_rejected)
        if payload is None:
            return
        if payload.get("scene") is None:
            self._finish()
            return
        scene = Scene.model_validate(payload["scene"])
        arrangement = payload.get("arrangement") or {}
        with self.lock:
            self.scene = scene
            self.position = int(payload.get("position") or 0)
            self.total = int(payload.get("total") or 1)
            self.arrangement = Arrangement(scene, arrangement.get("placements"))
            self.autosaver = Autosaver(
                self.api, scene.id, int(arrangement.get("seq") or 0),
                self.arrangement.placements, self._set_status,
            )
            self.selected = None
            with self.client.atomic():
                self._build_scene()
                self._build_gui()
            self.reset_view()
            chrome.reveal(self.client)

    def _build_scene(self) -> None:
        assert self.scene is not None and self.arrangement is not None
        scene = self.client.scene
        scene.reset()
        add_room(scene, self.scene)
        self.nodes = {}
        for obj in self.scene.objects:
            self.nodes[obj.id] = self._add_object(obj.id)
            self._show_pose(obj.id)
        self._refresh_overlaps()

    def _add_object(self, object_id: str) -> ObjectNodes:
        """The gizmo frame sits just above the object's top (so the mesh does not hide its
        handles); the mesh, its shadow and the overlap / selection markers hang below it."""
        assert self.scene is not None
        obj = self.scene.object(object_id)
        lift = obj.size[2] + GIZMO_LIFT
        gizmo_scale = max(0.12, min(0.3, 1.2 * max(obj.size[0], obj.size[1])))
        scene = self.client.scene
        name = f"{OBJECTS_ROOT}/{object_id}"
        control = scene.add_transform_controls(
            name, scale=gizmo_scale, active_axes=(True, True, False),
            # No plane handle (dragging the object itself does that); arrows and the yaw ring.
            disable_axes=True, disable_sliders=True, disable_rotations=True, depth_test=False,
            visible=False,
        )
        mesh = add_object(scene, name, self.scene, object_id, z_offset=-lift)
        marker_w, marker_d = obj.size[0] + 0.04, obj.size[1] + 0.04
        overlap = scene.add_image(f"{name}/overlap", footprint_marker(OVERLAP_COLOUR, 0.35), marker_w, marker_d,
                                  format="png", position=(0.0, 0.0, -lift + 0.0025), visible=False,
                                  cast_shadow=False, receive_shadow=False)
        selection = scene.add_image(f"{name}/selected", footprint_marker(SELECTION_COLOUR, 0.12), marker_w,
                                    marker_d, format="png", position=(0.0, 0.0, -lift + 0.0015), visible=False,
                                    cast_shadow=False, receive_shadow=False)
        nodes = ObjectNodes(control, mesh, overlap, selection, lift)
        control.on_update(lambda event, oid=object_id: self._on_gizmo(oid, event))
        mesh.on_click(lambda event, oid=object_id: self.select(oid))
        mesh.on_drag(lambda event, oid=object_id: self._on_mesh_drag(oid, event))
        return nodes

    def _show_pose(self, object_id: str) -> None:
        """Put the object's nodes where the arrangement says (or hide it while in the inventory)."""
        assert self.arrangement is not None
        nodes = self.nodes[object_id]
        pose = self.arrangement.poses.get(object_id)
        if pose is None:
            nodes.control.visible = False
            return
        (x0, x1), (y0, y1) = translation_limits(
            self.arrangement.surface_wh, self.arrangement.sizes[object_id], pose.yaw
        )
        nodes.control.translation_limits = ((x0, x1), (y0, y1), (nodes.lift, nodes.lift))
        nodes.control.position = (pose.x, pose.y, nodes.lift)
        nodes.control.wxyz = yaw_to_wxyz(pose.yaw)
        nodes.control.visible = True

    # --- interaction ----------------------------------------------------------------------------

    def place(self, object_id: str) -> None:
        with self.lock:
            if self.arrangement is None or object_id in self.arrangement.poses:
                return
            with self.client.atomic():
                self.arrangement.place(object_id)
                self._show_pose(object_id)
                self.select(object_id)
                self._after_change()

    def unplace(self, object_id: str) -> None:
        with self.lock:
            if self.arrangement is None:
                return
            with self.client.atomic():
                self.arrangement.unplace(object_id)
                self._show_pose(object_id)
                self.select(None)
                self._after_change()

    def rotate(self, object_id: str, delta: float) -> None:
        with self.lock:
            if self.arrangement is None or object_id not in self.arrangement.poses:
                return
            pose = self.arrangement.poses[object_id]
            with self.client.atomic():
                self._move_to(object_id, pose.x, pose.y, pose.yaw + delta)
                self._show_pose(object_id)
                self._after_change()

    def _move_to(self, object_id: str, x: float, y: float, yaw: float) -> Pose:
        """Store a pose (kept on the surface); say so when the edge rule moved the object."""
        assert self.arrangement is not None and self.scene is not None
        stored = self.arrangement.set_pose(object_id, x, y, yaw)
        if self.gui is not None:
            stopped = max(abs(stored.x - x), abs(stored.y - y)) > 1e-3
            note = (f"**The {self.scene.object(object_id).label.lower()} stopped at the edge** — objects stay "
                    f"fully on the {surface_word(self.scene)}." if stopped else "")
            if self.gui.edge.content != note:
                self.gui.edge.content = note
                self.gui.edge.visible = stopped
        return stored

    def nudge(self, direction: tuple[int, int], step: float) -> None:
        """Move the selected object by one step in table coordinates (keyboard and buttons)."""
        with self.lock:
            if self.arrangement is None or self.selected not in self.arrangement.poses:
                return
            object_id = self.selected
            pose = self.arrangement.poses[object_id]
            with self.client.atomic():
                self._move_to(object_id, pose.x + direction[0] * step, pose.y + direction[1] * step, pose.yaw)
                self._show_pose(object_id)
                self._after_change()

    def _move_button(self, value: str, directions: dict[str, tuple[int, int]], step: float) -> None:
        if value in directions:
            self.nudge(directions[value], step)

    def select_next(self) -> None:
        """Select the next placed object in the scene's order (keyboard: N)."""
        with self.lock:
            if self.arrangement is None or self.scene is None:
                return
            placed = [o for o in self.scene.object_ids if o in self.arrangement.poses]
            if not placed:
                return
            index = placed.index(self.selected) + 1 if self.selected in placed else 0
            self.select(placed[index % len(placed)])

    def select(self, object_id: str | None) -> None:
        with self.lock:
            if self.arrangement is None or (object_id is not None and object_id not in self.arrangement.poses):
                return
            with self.client.atomic():
                # Only the previously and the newly selected object change.
                for oid in {self.selected, object_id} - {None}:
                    nodes, chosen = self.nodes[oid], oid == object_id
                    nodes.control.disable_axes = not chosen
                    nodes.control.disable_rotations = not chosen
                    nodes.selection.visible = chosen
                self.selected = object_id
                self._refresh_selection_panel()

    def _on_gizmo(self, object_id: str, event: viser.TransformControlsEvent) -> None:
        with self.lock:
            if self.arrangement is None or object_id not in self.arrangement.poses:
                return
            target = event.target
            yaw = wxyz_to_yaw(target.wxyz)
            stored = self._move_to(object_id, float(target.position[0]), float(target.position[1]), yaw)
            if event.phase == "start" and self.selected != object_id:
                self.select(object_id)
            if event.phase == "end":
                # Rotating changes how much room the footprint needs: re-clamp and refresh limits.
                with self.client.atomic():
                    self._show_pose(object_id)
            elif abs(stored.x - target.position[0]) > 1e-6 or abs(stored.y - target.position[1]) > 1e-6:
                target.position = (stored.x, stored.y, self.nodes[object_id].lift)
            self._after_change()

    def _on_mesh_drag(self, object_id: str, event) -> None:
        """Grab an object and slide it over the surface: intersect the pointer ray with the
        horizontal plane through the grab point."""
        with self.lock:
            if self.arrangement is None or object_id not in self.arrangement.poses:
                return
            nodes = self.nodes[object_id]
            pose = self.arrangement.poses[object_id]
            if event.phase == "start":
                grab = np.array(event.start_position, dtype=float)
                nodes.grab_height = float(grab[2])
                nodes.grab_offset = grab[:2] - np.array([pose.x, pose.y])
                if self.selected != object_id:
                    self.select(object_id)
                return
            if nodes.grab_offset is None:
                return
            camera = np.array(self.client.camera.position, dtype=float)
            pointer = np.array(event.end_position, dtype=float)
            hit = ray_plane_z(camera, pointer - camera, nodes.grab_height)
            if hit is not None:
                target = hit[:2] - nodes.grab_offset
                stored = self._move_to(object_id, float(target[0]), float(target[1]), pose.yaw)
                nodes.control.position = (stored.x, stored.y, nodes.lift)
                self._after_change()
            if event.phase == "end":
                nodes.grab_offset = None

    def _after_change(self) -> None:
        self._refresh_overlaps()
        self._refresh_inventory()
        if self.autosaver is not None:
            self.autosaver.changed()

    def _refresh_overlaps(self) -> None:
        assert self.arrangement is not None
        hits = self.arrangement.overlapping()
        for oid, nodes in self.nodes.items():
            show = oid in hits
            if nodes.overlap.visible != show:
                nodes.overlap.visible = show
        if self.gui is not None:
            labels = [self.scene.object(o).label for o in self.scene.object_ids if o in hits]
            self.gui.overlap.content = (
                f"**Overlapping:** {', '.join(labels)} — move them apart." if labels else ""
            )
            self.gui.overlap.visible = bool(labels)

    # --- GUI ------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        assert self.scene is not None and self.arrangement is not None
        gui = self.client.gui
        gui.reset()
        gui.main_panel.dock_right()
        gui.main_panel.set_width(330)
        # Top to bottom: what to do, save status, the actions (always in view, even when the
        # list below scrolls on a small screen), the selected object, then the inventory.
        word = surface_word(self.scene)
        header = gui.add_markdown(scene_header(self.scene, self.position, self.total))
        progress = gui.add_progress_bar(100.0 * self.position / max(self.total, 1), color="teal")
        status = gui.add_markdown(STATUS_TEXT["saved"])
        last = self.position + 1 >= self.total
        next_button = gui.add_button(
            "Finish" if last else "Next scene", icon=viser.Icon.CHECK if last else viser.Icon.ARROW_RIGHT,
            disabled=True, color="green", hint="Enabled once every object is placed",
        )
        next_button.on_click(lambda _e: self._next_scene())
        reset_view = gui.add_button("Reset view", icon=viser.Icon.FOCUS_CENTERED, color="gray")
        reset_view.on_click(lambda _e: self.reset_view())
        overlap = gui.add_markdown("", visible=False)
        edge = gui.add_markdown("", visible=False)
        selected_note = gui.add_markdown("")
        select_next = gui.add_button(chrome.KEY_BUTTONS["KeyN"], icon=viser.Icon.POINTER, color="gray",
                                     visible=False, hint="Key N")
        select_next.on_click(lambda _e: self.select_next())
        move = gui.add_button_group(f"Move {chrome.MOVE_STEP * 100:.0f} cm", tuple(chrome.MOVE_DIRECTIONS), visible=False,
                                    hint="Arrow keys (▲ = away from you)")
        move.on_click(chrome.repeatable(lambda value: self._move_button(value, chrome.MOVE_DIRECTIONS, chrome.MOVE_STEP),
                                        self.ui.starts))
        fine = gui.add_button_group(f"Move {chrome.FINE_STEP * 100:.0f} cm", tuple(chrome.FINE_DIRECTIONS), visible=False,
                                    hint="Shift + arrow keys")
        fine.on_click(chrome.repeatable(lambda value: self._move_button(value, chrome.FINE_DIRECTIONS, chrome.FINE_STEP),
                                        self.ui.starts))
        rotate_left = gui.add_button(chrome.KEY_BUTTONS["KeyQ"], icon=viser.Icon.ROTATE_2, visible=False, hint="Key Q")
        rotate_right = gui.add_button(chrome.KEY_BUTTONS["KeyE"], icon=viser.Icon.ROTATE_CLOCKWISE_2, visible=False,
                                      hint="Key E")
        put_back = gui.add_button(chrome.KEY_BUTTONS["Delete"], icon=viser.Icon.ARROW_BACK_UP, visible=False,
                                  color="gray", hint="Delete key")
        deselect = gui.add_button(chrome.KEY_BUTTONS["Escape"], icon=viser.Icon.X, visible=False, color="gray",
                                  hint="Esc key")
        rotate_left.on_click(lambda _e: self.selected and self.rotate(self.selected, chrome.ROTATE_STEP))
        rotate_right.on_click(lambda _e: self.selected and self.rotate(self.selected, -chrome.ROTATE_STEP))
        put_back.on_click(lambda _e: self.selected and self.unplace(self.selected))
        deselect.on_click(lambda _e: self.select(None))
        g = Gui(header=header, progress=progress, status=status, overlap=overlap, edge=edge,
                inventory_note=gui.add_markdown(""), selected_note=selected_note, select_next=select_next,
                selection_buttons=[move, fine, rotate_left, rotate_right, put_back, deselect], next_button=next_button)
        self.gui = g
        for obj in self.scene.objects:
            button = gui.add_button(obj.label, icon=viser.Icon.PLUS, hint=f"Put the {obj.label.lower()} on the {word}")
            button.on_click(lambda _event, oid=obj.id: self.place(oid))
            g.inventory_buttons[obj.id] = button
        gui.add_markdown(how_to_text(word))
        self._refresh_inventory()
        self._refresh_selection_panel()
        self._refresh_overlaps()

    def _refresh_inventory(self) -> None:
        if self.gui is None or self.arrangement is None:
            return
        inventory = set(self.arrangement.inventory)
        word = surface_word(self.arrangement.scene)
        for oid, button in self.gui.inventory_buttons.items():
            show = oid in inventory
            if button.visible != show:
                button.visible = show
        note = (
            f"**Objects to place ({len(inventory)} left)** — click one to put it on the {word}:"
            if inventory else f"**All objects are on the {word}.** Arrange them as you like, then continue."
        )
        if self.gui.inventory_note.content != note:
            self.gui.inventory_note.content = note
        # The bar fills as objects are placed: finished scenes plus this scene's placed share.
        placed_share = 1 - len(inventory) / max(len(self.arrangement.scene.objects), 1)
        progress = round(100.0 * (self.position + placed_share) / max(self.total, 1), 1)
        if self.gui.progress.value != progress:
            self.gui.progress.value = progress
        # "Click an object to select it" only makes sense once something is on the surface.
        anything_placed = bool(self.arrangement.poses)
        if self.gui.selected_note is not None and self.gui.selected_note.visible != anything_placed:
            self.gui.selected_note.visible = anything_placed
        if self.gui.select_next.visible != anything_placed:
            self.gui.select_next.visible = anything_placed
        if self.gui.next_button is not None and self.gui.next_button.disabled == bool(not inventory):
            self.gui.next_button.disabled = bool(inventory)

    def _refresh_selection_panel(self) -> None:
        if self.gui is None or self.scene is None or self.gui.selected_note is None:
            return
        chosen = self.selected is not None
        self.gui.selected_note.content = (
            f"**Selected: {self.scene.object(self.selected).label}**" if chosen
            else f"<small>Click an object on the {surface_word(self.scene)} to select it.</small>"
        )
        for button in self.gui.selection_buttons:
            button.visible = chosen

    def _set_status(self, status: SaveStatus) -> None:
        if self.gui is not None and not self.closed:
            text = STATUS_TEXT[status]
            if self.gui.status.content != text:
                self.gui.status.content = text

    def _on_camera(self, camera: viser.CameraHandle) -> None:
        """Re-frame when the canvas changes shape (the panel docking, a resized window) as long as
        the participant has not moved the camera themselves."""
        framed = self._framed
        if framed is None or not camera.image_height:
            return
        aspect = camera.image_width / camera.image_height
        if abs(aspect - framed[0]) > 0.01 and np.allclose(camera.position, framed[1], atol=2e-3):
            self.reset_view()

    def reset_view(self) -> None:
        if self.scene is not None:
            self._framed = frame_camera(self.client, self.scene)

    # --- next scene, finish ---------------------------------------------------------------------

    def _next_scene(self) -> None:
        with self.lock:
            if self.arrangement is None or not self.arrangement.complete or self.autosaver is None:
                return
            assert self.gui is not None and self.gui.next_button is not None
            self.gui.next_button.disabled = True
            autosaver = self.autosaver
        try:
            autosaver.submit()
        except ApiRejected as error:
            self.show_message("Could not continue", str(error.detail), closable=True)
            with self.lock:
                self.gui.next_button.disabled = False
            return
        self._set_status("saved")
        self._load_next_scene()

    def _finish(self) -> None:
        assert self.api is not None
        answer = self._call_until_reachable(self.api.finish, on_rejected=self._finish_rejected)
        if answer is None:
            return
        with self.lock:
            self.client.scene.reset()
            self.client.gui.reset()
            self.client.gui.add_markdown("**Thank you — all your arrangements are stored.**")
            self.messages.show("Finished — thank you!",
                               finish_html(answer.get("completion_code"), answer.get("redirect_url")), html_body=True)

    def _finish_rejected(self, error: ApiRejected) -> None:
        if error.status == 401:
            self._token_rejected(error)
            return
        # 409: a scene is not submitted yet (e.g. another tab): go back to the scenes.
        self._load_next_scene()

    def show_message(self, title: str, body: str, closable: bool = False) -> None:
        self.messages.show(title, body, closable)

    def deactivate(self) -> None:
        """A newer tab took over: nothing here may look live (no save status, no scene)."""
        with self.lock:
            self.gui = None
            self.client.scene.reset()
            self.client.gui.reset()
            self.client.gui.add_markdown("**This tab is inactive.** Your work continues in your newest tab.")
        self.show_message("Continued in another tab",
                          "You opened this study in another tab or window. This tab is inactive now: "
                          "please continue there. Nothing is lost.")

    def close(self, flush: bool) -> None:
        """Stop autosaving (after one last save of pending changes)."""
        self.closed = True
        if self.autosaver is not None:
            if flush:
                self.autosaver.flush()
            self.autosaver.stop()


def scene_header(scene: Scene, position: int, total: int) -> str:
    """The scene's task, and on the first scene a one-line start."""
    text = f"**Scene {position + 1} of {total}** · {scene.title}\n\n{scene.instructions}"
    if position == 0:
        text += (f"\n\n**How to start:** click an object in the list below to put it on the "
                 f"{surface_word(scene)}, then drag it where you want it.")
    return text


def how_to_text(word: str) -> str:
    """What the controls of this view do (mouse and keyboard), in the participant's words."""
    return (
        f"<small>**Mouse:** click an object in the list to put it on the {word} · drag an object to move it · "
        "drag the ring around the selected object to turn it · drag the background to look around, "
        "scroll to zoom, right-drag to pan.<br>"
        f"**Keyboard:** Tab to a list entry and press Enter to place it · N selects the next object · "
        f"arrow keys move it {chrome.MOVE_STEP * 100:.0f} cm (Shift: {chrome.FINE_STEP * 100:.0f} cm; ▲ = away from you) · "
        "Q / E turn it 15° · Delete puts it back · Esc deselects.</small>"
    )


def stored_identity(stored: str | None) -> Identity | None:
    """The identity a tab kept in localStorage (SESSION_KEY), None when absent or malformed."""
    if not stored:
        return None
    try:
        data = json.loads(stored)
        return Identity(str(data["study"]), str(data["token"]))
    except (ValueError, KeyError, TypeError):
        return None


def finish_html(completion_code: str | None, redirect_url: str | None) -> str:
    """The finish message, shown only after the server confirmed that everything is stored."""
    parts = ['<div style="font-size:1rem;line-height:1.5">',
             "<p>All your arrangements have been stored. Thank you for taking part!</p>"]
    if completion_code:
        parts.append(
            '<p>Your completion code:</p><p><span id="completion-code" style="display:inline-block;'
            "font:600 1.7rem ui-monospace,Menlo,Consolas,monospace;letter-spacing:.08em;padding:10px 18px;"
            'border:1px dashed #2e7d60;border-radius:10px;background:#eef4f1;user-select:all">'
            f"{html.escape(completion_code)}</span></p>"
        )
    if redirect_url and redirect_url.startswith(("https://", "http://")):
        parts.append(
            f'<p><a href="{html.escape(redirect_url, quote=True)}" style="display:inline-block;padding:10px 20px;'
            'border-radius:10px;background:#2e7d60;color:#fff;font-weight:600;text-decoration:none">'
            "Continue to confirm your participation</a></p>"
        )
    if not completion_code and not redirect_url:
        parts.append("<p>You can close this tab now.</p>")
    return "".join(parts) + "</div>"

