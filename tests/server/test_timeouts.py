"""Half-open connections are timed out. A client that connects and
sends nothing, stops half-way through its headers, or sends fewer body bytes than announced,
gets a 408 and a closed connection after the configured read deadline; a normal request on the
same server is unaffected."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import httpx
import pytest

from server.config import Settings
from tests.kit.api import LiveServer


@pytest.fixture
def strict_server(settings: Settings) -> Iterator[LiveServer]:
    server = LiveServer(settings.model_copy(update={"header_timeout": 0.5, "body_timeout": 0.5}))
    yield server
    server.stop()


def _answer_of(url: str, sent: bytes) -> bytes:
    """Everything the server sends until it closes the connection (the recv timeout is only a
    bound on the wait: a server that never closes fails the test)."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=15) as sock:
        sock.sendall(sent)
        chunks = []
        while chunk := sock.recv(4096):
            chunks.append(chunk)
    return b"".join(chunks)


@pytest.mark.parametrize(
    "sent",
    [
        b"",  # connects, says nothing
        b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow",  # headers never finished
        b"PUT /api/participant/scenes/abstract_1/draft HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        b'Authorization: Bearer tsp_x\r\nContent-Length: 100\r\n\r\n{"seq": 1,',  # body never finished
    ],
    ids=["silent", "half headers", "half body"],
)
def test_a_stalled_request_is_answered_408_and_closed(strict_server: LiveServer, sent: bytes) -> None:
    answer = _answer_of(strict_server.url, sent)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert httpx.get(f"{strict_server.url}/healthz", timeout=30).status_code == 200  # a loaded machine answers slowly
