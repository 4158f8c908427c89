"""The camera a tab's browser shows, as the browser itself last reported it.

viser's `client.camera` holds the browser's last camera message, but also takes whatever the
server assigns (`camera.position = ...`) the moment it is assigned: the browser only gets there
later (camera-controls glides over a few frames, and a busy software-rendered page takes longer),
and a report sent before the assignment arrived can still overwrite it afterwards. A pointer ray
laid from that camera through a point the browser computed with its own camera misses where the
pointer meets the table. `BrowserCamera` keeps only what the browser reported, recorded on
viser's event loop in the order the messages came, so a drag handled after a camera message
sees that camera.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import viser


@dataclass(frozen=True)
class CameraReport:
    """One camera message of the browser (OpenCV convention, vertical `fov` in radians, the
    canvas's size in drawing-buffer pixels). `seq` counts the messages of the tab."""

    position: np.ndarray
    wxyz: np.ndarray
    look_at: np.ndarray
    fov: float
    image_width: int
    image_height: int
    seq: int

    @classmethod
    def of(cls, camera: viser.CameraHandle, seq: int) -> CameraReport:
        return cls(
            np.array(camera.position, dtype=float),
            np.array(camera.wxyz, dtype=float),
            np.array(camera.look_at, dtype=float),
            float(camera.fov),
            int(camera.image_width),
            int(camera.image_height),
            seq,
        )


class BrowserCamera:
    """The tab's camera as its browser reports it. Create it when the tab connects, before the
    server moves the camera: it starts from the camera viser holds then, the browser's own first
    message (which admitted the tab; after a reconnect, the camera the browser still shows)."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self._lock = threading.Lock()
        self._seq = 0
        self._latest = CameraReport.of(client.camera, 0)

        async def record(camera: viser.CameraHandle) -> None:  # inline on viser's event loop, in order
            with self._lock:
                self._seq += 1
                self._latest = CameraReport.of(camera, self._seq)

        client.camera.on_update(record)

    @property
    def latest(self) -> CameraReport:
        with self._lock:
            return self._latest
