"""One participant's work on one scene, without viser: the layout being edited (the tab's working
copy of the scene's arrangement) and the autosaver that streams it to the REST API (debounced,
with increasing sequence numbers).

Sequence numbers: the REST server stores the seq of the last applied save and ignores any save
whose seq is not above it. A session starts from the stored seq it loaded (so a reload, a second
tab or a server restart continue above it) and, should the server ever answer `applied: false`,
jumps above the server's seq and sends the latest state again -- the client always sends its
whole current arrangement, so re-sending it under a newer seq is always correct.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from server.ui.api_client import ApiRejected, RestClient, retrying
from server.ui.geometry import Pose, clamp_to_surface, free_spot, overlapping_ids, wrap_angle
from sim_scenes.schema import Scene

DEBOUNCE_SECONDS = 0.3
# During a long drag a pure trailing debounce would never fire; save at least this often.
MAX_UNSAVED_SECONDS = 1.0

SaveStatus = Literal["saved", "saving", "reconnecting", "stopped"]


class Layout:
    """Poses of the placed objects of one scene as the tab edits them (stored as the scene's
    arrangement); unplaced objects are in the inventory."""

    def __init__(self, scene: Scene, placements: list[dict] | None = None) -> None:
        self.scene = scene
        self.surface_wh = (scene.surface.width, scene.surface.depth)
        self.sizes = {o.id: (o.size[0], o.size[1]) for o in scene.objects}
        self.poses: dict[str, Pose] = {}
        stored = {p["object"]: p for p in placements or []}
        for obj in scene.objects:
            p = stored.get(obj.id)
            if p is not None and p.get("placed", True):
                self.poses[obj.id] = Pose(float(p["x"]), float(p["y"]), float(p["yaw"]))
            elif p is None and not obj.in_inventory and obj.start is not None:
                self.poses[obj.id] = Pose(*obj.start)

    @property
    def inventory(self) -> list[str]:
        return [o.id for o in self.scene.objects if o.id not in self.poses]

    @property
    def complete(self) -> bool:
        return not self.inventory

    def place(self, object_id: str) -> Pose:
        occupied = {i: (pose, self.sizes[i]) for i, pose in self.poses.items()}
        pose = free_spot(self.surface_wh, self.sizes[object_id], occupied)
        self.poses[object_id] = pose
        return pose

    def set_pose(self, object_id: str, x: float, y: float, yaw: float) -> Pose:
        """Store a pose, clamped so that the footprint stays on the surface; returns the stored pose."""
        pose = clamp_to_surface(Pose(x, y, wrap_angle(yaw)), self.surface_wh, self.sizes[object_id])
        self.poses[object_id] = pose
        return pose

    def unplace(self, object_id: str) -> None:
        self.poses.pop(object_id, None)

    def overlapping(self) -> set[str]:
        return overlapping_ids(self.poses, {i: self.sizes[i] for i in self.poses})

    def placements(self) -> list[dict]:
        out = []
        for obj in self.scene.objects:
            pose = self.poses.get(obj.id)
            if pose is None:
                out.append({"object": obj.id, "x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0, "placed": False})
            else:
                out.append({"object": obj.id, "x": pose.x, "y": pose.y, "z": 0.0, "yaw": pose.yaw, "placed": True})
        return out


@dataclass
class SaveTiming:
    """For the benchmark: when a change was first made and when the server confirmed it."""

    changed_at: float
    confirmed_at: float


class Autosaver:
    """Background thread that PUTs the latest arrangement of one scene."""

    def __init__(
        self,
        api: RestClient,
        scene_id: str,
        stored_seq: int,
        snapshot: Callable[[], list[dict]],
        on_status: Callable[[SaveStatus], None],
    ) -> None:
        self._api, self._scene_id, self._snapshot, self._on_status = api, scene_id, snapshot, on_status
        self._seq = stored_seq
        self._cond = threading.Condition()
        self._send_lock = threading.Lock()  # one request of this scene in flight, in seq order
        self._dirty_since: float | None = None
        self._last_change = 0.0
        self._stopped = False
        self.timings: list[SaveTiming] = []
        self._thread = threading.Thread(target=self._run, name=f"autosave-{scene_id}", daemon=True)
        self._thread.start()

    @property
    def seq(self) -> int:
        return self._seq

    def changed(self) -> None:
        now = time.monotonic()
        with self._cond:
            self._last_change = now
            if self._dirty_since is None:
                self._dirty_since = now
                # Only the first change wakes the saver: a later one moves the due time later,
                # which the saver sees when its wait for the earlier one ends (a wake-up per drag
                # update was a thread switch per update).
                self._cond.notify()

    def _due_in(self, now: float) -> float | None:
        if self._dirty_since is None:
            return None
        return max(0.0, min(self._last_change + DEBOUNCE_SECONDS, self._dirty_since + MAX_UNSAVED_SECONDS) - now)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stopped:
                    wait = self._due_in(time.monotonic())
                    if wait == 0.0:
                        break
                    self._cond.wait(wait)
                if self._stopped:
                    return
            self._save_pending()

    def _save_pending(self) -> bool:
        """Send the current state if it has unsaved changes; True once saved (or nothing to save)."""
        with self._send_lock:
            with self._cond:
                changed_at = self._dirty_since
                self._dirty_since = None
            if changed_at is None:
                return True
            placements = self._snapshot()
            try:
                self._request_with_retry(lambda seq: self._api.save_draft(self._scene_id, seq, placements))
            except ApiRejected:
                # 409 after a submit elsewhere or 422: nothing more to save for this scene.
                self._on_status("stopped")
                return False
            except _Stopped:
                with self._cond:
                    self._dirty_since = self._dirty_since or changed_at
                return False
            self.timings.append(SaveTiming(changed_at, time.monotonic()))
            with self._cond:
                idle = self._dirty_since is None
            if idle:
                self._on_status("saved")
            return True

    def _request_with_retry(self, send: Callable[[int], dict]) -> dict:
        """Send under the next seq, retried (api_client.retrying) while the API is unavailable
        until it is stored; a stop ends the retries."""
        first = True

        def attempt() -> dict:
            nonlocal first
            if self._stopped and not first:
                raise _Stopped()
            self._on_status("saving" if first else "reconnecting")
            first = False
            answer = send(self._seq + 1)
            while not answer.get("applied", True) and answer.get("state") != "submitted":
                # Someone (an older tab) saved above our seq: continue above theirs.
                self._seq = max(self._seq + 1, int(answer["seq"]))
                answer = send(self._seq + 1)
            self._seq = max(self._seq + 1, int(answer["seq"]))
            return answer

        return retrying(on_retry=lambda: self._on_status("reconnecting"), sleep=self._pause)(attempt)

    def _pause(self, seconds: float) -> None:
        """A retry's wait, cut short by stop()."""
        with self._cond:
            self._cond.wait_for(lambda: self._stopped, timeout=seconds)

    def submit(self) -> dict:
        """Store the final arrangement (blocking; retries while the API is unreachable)."""
        with self._send_lock:
            with self._cond:
                self._dirty_since = None
            placements = self._snapshot()
            answer = self._request_with_retry(lambda seq: self._api.submit(self._scene_id, seq, placements))
        self.stop()
        return answer

    def flush(self) -> bool:
        """Save any pending change now (blocking)."""
        return self._save_pending()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()


class _Stopped(Exception):
    pass
