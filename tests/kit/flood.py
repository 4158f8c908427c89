"""An attacker's websocket flood on the viser app, for tests and benchmarks: raw TCP sockets that
complete viser's websocket handshake (right subprotocol, a made-up hand-off ticket), optionally
send one camera message (which makes viser treat them as connected tabs) and then never read or
answer anything. Source addresses are picked from 127.0.0.0/8, so one test machine plays many
attackers."""

from __future__ import annotations

import base64
import os
import socket
import struct

import msgspec
import viser
from viser import _messages


def camera_frame() -> bytes:
    """One masked binary websocket frame carrying a viser camera message."""
    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, -1.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=600,
        image_width=800,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    payload = msgspec.msgpack.encode(message.as_serializable_dict())
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    assert len(payload) < 65536
    return b"\x82" + struct.pack("!BH", 0x80 | 126, len(payload)) + mask + masked


class SilentSockets:
    """Opened sockets stay open until close(); `closed_by_server()` counts those the server cut."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sockets: list[socket.socket] = []
        self._gone: set[int] = set()

    def open(self, count: int, sources: list[str], speak: bool) -> None:
        """`count` sockets, round robin over the source addresses; `speak`: send one camera
        message after the handshake (a 'silent' tab), else nothing at all (an 'idle' one)."""
        for i in range(count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.bind((sources[i % len(sources)], 0))
            sock.settimeout(10)
            sock.connect(("127.0.0.1", self.port))
            key = base64.b64encode(os.urandom(16)).decode()
            sock.sendall(
                f"GET /?handoff=study.made-up-ticket-{i} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n".encode()
            )
            answer = b""
            while b"\r\n\r\n" not in answer:
                chunk = sock.recv(4096)
                if not chunk:
                    break
                answer += chunk
            assert answer.startswith(b"HTTP/1.1 101"), answer[:200]
            if speak:
                try:
                    sock.sendall(camera_frame())
                except OSError:  # already cut by the server
                    pass
            self.sockets.append(sock)

    def closed_by_server(self) -> int:
        """Drain what the server sent (the attacker finally reads) and count sockets at EOF."""
        for index, sock in enumerate(self.sockets):
            if index in self._gone:
                continue
            sock.setblocking(False)
            try:
                while True:
                    chunk = sock.recv(1 << 16)
                    if not chunk:
                        self._gone.add(index)
                        break
            except BlockingIOError:
                pass
            except OSError:  # reset by the server
                self._gone.add(index)
        return len(self._gone)

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()

    def __enter__(self) -> SilentSockets:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
