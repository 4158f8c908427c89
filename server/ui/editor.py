"""The scene editor of one participant's tab: the 3D scene of one scene (room, objects, gizmos)
and what the participant does to it (place, drag, turn, nudge, select, put back). Every change
goes into the tab's Layout (server/ui/session.py), which keeps objects on the surface, is shown
in the side panel (server/ui/panel.py) and is autosaved."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from server.ui.camera import BrowserCamera
from server.ui.geometry import Pose, ray_plane_z, translation_limits, wxyz_to_yaw, yaw_to_wxyz
from server.ui.look import OVERLAP_COLOUR, SELECTION_COLOUR, footprint_marker
from server.ui.panel import SidePanel
from server.ui.session import Autosaver, Layout
from server.ui.stage import OBJECTS_ROOT, add_object, add_room, frame_camera
from sim_scenes.schema import Scene

GIZMO_LIFT = 0.012  # gizmo sits just above the object's top so the mesh does not hide it
MARKER_MARGIN = 0.04  # the overlap and selection outlines extend this far around the footprint
# While a pose stream runs (~20 updates a second), the overlap outlines follow at most this often
# (the test of every pair was the largest part of an update); its last message always refreshes them.
OVERLAP_REFRESH_SECONDS = 0.1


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


PoseHandler = Callable[[str, Any], None]  # (object id, viser drag or gizmo event)


class PoseInbox:
    """A tab's pose streams (object drags and gizmo turns, ~20 updates a second each), applied in
    arrival order under the editor's lock. viser awaits async callbacks on its event loop in the
    order the messages came; applying an update right there (a few hundred microseconds) saves a
    thread-pool hop per update, which at a few hundred participants cost more than the update, and
    keeps the order (pool callbacks may run out of order, leaving an object at an older pose).
    The event loop serves every tab, so it never waits for the lock: while the lock is busy (a
    click being handled on the pool) updates wait here and one pool thread applies them, and
    consecutive updates of one object collapse into the newest (only the last pose of a stream is
    shown and saved; "start" and "end" are kept)."""

    def __init__(self, lock: threading.RLock, executor: Executor) -> None:
        self._lock, self._executor = lock, executor
        self._guard = threading.Lock()  # the queue and the draining flag
        self._queue: list[tuple[PoseHandler, str, Any]] = []
        self._draining = False

    async def offer(self, handler: PoseHandler, object_id: str, event: Any) -> None:
        """Called on viser's event loop (an async callback): apply now, or queue for the drain."""
        with self._guard:
            self._enqueue(handler, object_id, event)
            if self._draining:
                return
            if not self._lock.acquire(blocking=False):
                self._draining = True
                self._executor.submit(self._drain)
                return
        try:
            self._apply_queued()
        finally:
            self._lock.release()

    def _enqueue(self, handler: PoseHandler, object_id: str, event: Any) -> None:
        last = self._queue[-1] if self._queue else None
        if (
            last is not None
            and last[0] == handler
            and last[1] == object_id
            and last[2].phase == "update"
            and event.phase != "start"
        ):
            self._queue[-1] = (handler, object_id, event)  # an update or end supersedes the update before it
        else:
            self._queue.append((handler, object_id, event))

    def apply_pending(self) -> None:
        """With the editor's lock held: apply what is queued now instead of leaving it to the
        drain. A click handled on viser's pool after a pose stream (e.g. "Next scene") must see
        the stream's last pose, and the drain may not have run yet."""
        self._apply_queued()

    def _apply_queued(self) -> None:
        """With the editor's lock held: apply everything queued, oldest first."""
        while True:
            with self._guard:
                batch, self._queue = self._queue, []
            if not batch:
                return
            for handler, object_id, event in batch:
                handler(object_id, event)

    def _drain(self) -> None:
        """On a pool thread: wait for the lock, apply the queue, hand the stream back to the loop."""
        with self._lock:
            try:
                self._apply_queued()
            finally:
                with self._guard:
                    self._draining = False
                    stranded = bool(self._queue)  # queued after the last batch, before the flag fell
                    if stranded:
                        self._draining = True
            if stranded:
                self._executor.submit(self._drain)


class SceneEditor:
    """One scene in one tab: builds its 3D scene and side panel, then applies the participant's
    actions (viser runs button callbacks on a thread pool, pose streams come through the
    PoseInbox on its event loop: hence the lock)."""

    def __init__(
        self,
        client: viser.ClientHandle,
        scene: Scene,
        layout: Layout,
        autosaver: Autosaver,
        position: int,
        total: int,
        on_next: Callable[[], None],
        executor: Executor,
        camera: BrowserCamera,
        frame: bool = True,
    ) -> None:
        """`frame=False`: the camera is left where it is until `reset_view()` (the caller frames
        the scene once the canvas has its final shape)."""
        self.client, self.scene, self.layout, self.autosaver = client, scene, layout, autosaver
        # What the browser shows (server/ui/camera.py, created when the tab connected): the
        # pointer's ray starts at this camera.
        self.camera = camera
        self.lock = threading.RLock()
        self.poses = PoseInbox(self.lock, executor)
        self.selected: str | None = None
        self._framed: tuple[float, tuple[float, float, float]] | None = None
        # Only what is on the surface is sent: an object's nodes are added when it is first put
        # there, so the first picture (often the empty table) is drawn sooner.
        self.nodes: dict[str, ObjectNodes] = {}
        self._overlaps_at = 0.0  # when the overlap outlines were last refreshed (monotonic)
        with client.atomic():
            client.scene.reset()
            add_room(client.scene, scene)
            for object_id in layout.poses:
                self._show_pose(object_id)
            self.panel = SidePanel(client, self, position, total, on_next, executor)
            self.panel.show_inventory(layout.inventory)
            self.panel.show_selection(None)
            self._refresh_overlaps()
        if frame:
            self.reset_view()

    def _add_object(self, object_id: str) -> ObjectNodes:
        """The gizmo frame sits just above the object's top (so the mesh does not hide its
        handles); the mesh, its shadow and the overlap / selection markers hang below it."""
        obj = self.scene.object(object_id)
        lift = obj.size[2] + GIZMO_LIFT
        gizmo_scale = max(0.12, min(0.3, 1.2 * max(obj.size[0], obj.size[1])))
        scene = self.client.scene
        name = f"{OBJECTS_ROOT}/{object_id}"
        control = scene.add_transform_controls(
            name,
            scale=gizmo_scale,
            active_axes=(True, True, False),
            # No plane handle (dragging the object itself does that); arrows and the yaw ring.
            disable_axes=True,
            disable_sliders=True,
            disable_rotations=True,
            depth_test=False,
            visible=False,
        )

        async def gizmo_moved(event: viser.TransformControlsEvent) -> None:
            await self.poses.offer(self._on_gizmo, object_id, event)

        async def mesh_dragged(event: viser.SceneNodeDragEvent) -> None:
            await self.poses.offer(self._on_mesh_drag, object_id, event)

        control.on_update(gizmo_moved)
        mesh = add_object(scene, name, self.scene, object_id, z_offset=-lift)
        mesh.on_click(lambda _event: self.select(object_id))
        mesh.on_drag(mesh_dragged)
        width, depth = obj.size[0] + MARKER_MARGIN, obj.size[1] + MARKER_MARGIN
        overlap = scene.add_image(
            f"{name}/overlap",
            footprint_marker(OVERLAP_COLOUR, 0.35),
            width,
            depth,
            format="png",
            position=(0.0, 0.0, -lift + 0.0025),
            visible=False,
            cast_shadow=False,
            receive_shadow=False,
        )
        selection = scene.add_image(
            f"{name}/selected",
            footprint_marker(SELECTION_COLOUR, 0.12),
            width,
            depth,
            format="png",
            position=(0.0, 0.0, -lift + 0.0015),
            visible=False,
            cast_shadow=False,
            receive_shadow=False,
        )
        return ObjectNodes(control, mesh, overlap, selection, lift)

    def _show_pose(self, object_id: str) -> None:
        """Put the object's nodes where the layout says (or hide it while in the inventory)."""
        pose = self.layout.poses.get(object_id)
        if pose is None:
            if object_id in self.nodes:
                self.nodes[object_id].control.visible = False
            return
        if object_id not in self.nodes:
            self.nodes[object_id] = self._add_object(object_id)
        nodes = self.nodes[object_id]
        (x0, x1), (y0, y1) = translation_limits(self.layout.surface_wh, self.layout.sizes[object_id], pose.yaw)
        nodes.control.translation_limits = ((x0, x1), (y0, y1), (nodes.lift, nodes.lift))
        nodes.control.position = (pose.x, pose.y, nodes.lift)
        nodes.control.wxyz = yaw_to_wxyz(pose.yaw)
        nodes.control.visible = True

    # --- the participant's actions --------------------------------------------------------------

    def settle(self) -> None:
        """Apply the pose updates still waiting for the lock: they arrived before whatever the
        caller is handling now (the layout read next is the one the participant left)."""
        with self.lock:
            self.poses.apply_pending()

    def place(self, object_id: str) -> None:
        with self.lock:
            if object_id in self.layout.poses:
                return
            with self.client.atomic():
                self.layout.place(object_id)
                self._show_pose(object_id)
                self.select(object_id)
                self._after_change()

    def unplace(self, object_id: str) -> None:
        with self.lock, self.client.atomic():
            self.layout.unplace(object_id)
            self._show_pose(object_id)
            self.select(None)
            self._after_change()

    def rotate(self, object_id: str, delta: float) -> None:
        with self.lock:
            if object_id not in self.layout.poses:
                return
            pose = self.layout.poses[object_id]
            with self.client.atomic():
                self._move_to(object_id, pose.x, pose.y, pose.yaw + delta)
                self._show_pose(object_id)
                self._after_change()

    def nudge(self, direction: tuple[int, int], step: float) -> None:
        """Move the selected object by one step in table coordinates (keyboard and buttons)."""
        with self.lock:
            if self.selected not in self.layout.poses:
                return
            object_id = self.selected
            pose = self.layout.poses[object_id]
            with self.client.atomic():
                self._move_to(object_id, pose.x + direction[0] * step, pose.y + direction[1] * step, pose.yaw)
                self._show_pose(object_id)
                self._after_change()

    def select_next(self) -> None:
        """Select the next placed object in the scene's order (keyboard: N)."""
        with self.lock:
            placed = [o for o in self.scene.object_ids if o in self.layout.poses]
            if not placed:
                return
            index = placed.index(self.selected) + 1 if self.selected in placed else 0
            self.select(placed[index % len(placed)])

    def select(self, object_id: str | None) -> None:
        with self.lock:
            if object_id is not None and object_id not in self.layout.poses:
                return
            with self.client.atomic():
                # Only the previously and the newly selected object change.
                for oid in {o for o in (self.selected, object_id) if o is not None}:
                    nodes, chosen = self.nodes[oid], oid == object_id
                    nodes.control.disable_axes = not chosen
                    nodes.control.disable_rotations = not chosen
                    nodes.selection.visible = chosen
                self.selected = object_id
                self.panel.show_selection(object_id)

    def _on_gizmo(self, object_id: str, event: viser.TransformControlsEvent) -> None:
        with self.lock:
            if object_id not in self.layout.poses:
                return
            target = event.target
            stored = self._move_to(object_id, float(target.position[0]), float(target.position[1]), wxyz_to_yaw(target.wxyz))
            if event.phase == "start" and self.selected != object_id:
                self.select(object_id)
            if event.phase == "end":
                # Rotating changes how much room the footprint needs: re-clamp and refresh limits.
                with self.client.atomic():
                    self._show_pose(object_id)
            elif abs(stored.x - target.position[0]) > 1e-6 or abs(stored.y - target.position[1]) > 1e-6:
                target.position = (stored.x, stored.y, self.nodes[object_id].lift)
            self._after_change(streaming=event.phase == "update")

    def _on_mesh_drag(self, object_id: str, event: viser.SceneNodeDragEvent) -> None:
        """Grab an object and slide it over the surface: intersect the pointer ray with the
        horizontal plane through the grab point. The browser gives a point on the ray (the pointer
        on its drag plane, found with the camera it shows); the ray starts at that camera, as the
        browser last reported it (not one the server asked for that the browser may not show yet)."""
        with self.lock:
            if object_id not in self.layout.poses:
                return
            nodes = self.nodes[object_id]
            pose = self.layout.poses[object_id]
            if event.phase == "start":
                grab = np.array(event.start_position, dtype=float)
                nodes.grab_height = float(grab[2])
                nodes.grab_offset = grab[:2] - np.array([pose.x, pose.y])
                if self.selected != object_id:
                    self.select(object_id)
                return
            if nodes.grab_offset is None:
                return
            camera = self.camera.latest.position
            pointer = np.array(event.end_position, dtype=float)
            hit = ray_plane_z(camera, pointer - camera, nodes.grab_height)
            if hit is not None:
                target = hit[:2] - nodes.grab_offset
                stored = self._move_to(object_id, float(target[0]), float(target[1]), pose.yaw)
                nodes.control.position = (stored.x, stored.y, nodes.lift)
                self._after_change(streaming=event.phase == "update")
            if event.phase == "end":
                nodes.grab_offset = None

    # --- the rules' consequences ----------------------------------------------------------------

    def _move_to(self, object_id: str, x: float, y: float, yaw: float) -> Pose:
        """Store a pose (kept on the surface); say so when the edge rule moved the object."""
        stored = self.layout.set_pose(object_id, x, y, yaw)
        stopped = max(abs(stored.x - x), abs(stored.y - y)) > 1e-3
        self.panel.show_edge_stop(object_id if stopped else None)
        return stored

    def _after_change(self, streaming: bool = False) -> None:
        """What follows any change of the layout; `streaming`: one update of a drag or turn."""
        now = time.monotonic()
        if not streaming or now - self._overlaps_at >= OVERLAP_REFRESH_SECONDS:
            self._overlaps_at = now
            self._refresh_overlaps()
        self.panel.show_inventory(self.layout.inventory)
        self.autosaver.changed()

    def _refresh_overlaps(self) -> None:
        hits = self.layout.overlapping()
        for oid, nodes in self.nodes.items():
            if nodes.overlap.visible != (oid in hits):
                nodes.overlap.visible = oid in hits
        self.panel.show_overlaps(hits)

    # --- camera ---------------------------------------------------------------------------------

    def reset_view(self, aspect: float | None = None) -> None:
        """Frame the scene for the canvas the browser last reported, or for `aspect` (width /
        height) when it is known to be about to take that shape."""
        self._framed = frame_camera(self.client, self.scene, aspect)

    def on_camera(self, camera: viser.CameraHandle) -> None:
        """Re-frame when the canvas changes shape (the panel docking, a resized window, a
        docked canvas other than the one framed for) as long as the participant has not moved the
        camera themselves."""
        framed = self._framed
        if framed is None or not camera.image_height:
            return
        aspect = camera.image_width / camera.image_height
        if abs(aspect - framed[0]) > 0.01 and np.allclose(camera.position, framed[1], atol=2e-3):
            self.reset_view()
