"""server/ui/viser_compat.py is the only place that reads viser's private internals (the live
websocket connection's request path, which carries the study hand-off ticket). These tests fail
loudly when an installed viser no longer has them, before any participant meets a broken link.
No browser: a raw websocket client speaks viser's handshake."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
import viser
from packaging.specifiers import SpecifierSet
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.ui import viser_compat
from tests.kit.driver import wait_until
from tests.kit.flood import SilentSockets

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


@dataclass
class _Client:
    client_id: int


@pytest.fixture
def viser_server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_installed_viser_is_the_supported_and_pinned_range() -> None:
    supported = SpecifierSet(",".join(viser_compat.SUPPORTED_VISER))
    assert viser.__version__ in supported, f"viser {viser.__version__} is outside {supported}: re-check server/ui/viser_compat.py"
    dependencies = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    (pin,) = [d for d in dependencies if re.match(r"viser\b", d)]
    assert SpecifierSet(pin[len("viser") :]) == supported, "pyproject.toml's viser pin and SUPPORTED_VISER differ"


def test_ticket_in_the_websocket_url_is_read_back_from_the_live_connection(viser_server) -> None:
    port = viser_server.get_port()
    live = viser_server._websock_server._live_connections  # the private structure viser_compat relies on
    assert isinstance(live, dict), "viser's live-connection registry changed shape"

    # The synchronous client: Playwright's sync API may already run an event loop in this thread.
    url = f"ws://127.0.0.1:{port}/?handoff=demo.TICKET123"
    with connect(url, subprotocols=[f"viser-v{viser.__version__}"], proxy=None) as socket:
        ids = wait_until(lambda: list(live), 10.0, 0.02, "viser to register the connection")
        client = _Client(ids[0])  # client ids start at 0, so wait for the list, not the id
        assert viser_compat.websocket_request_path(viser_server, client) == "/?handoff=demo.TICKET123"
        assert viser_compat.websocket_query_param(viser_server, client, "handoff") == "demo.TICKET123"
        assert viser_compat.websocket_query_param(viser_server, client, "other") is None
        # Cutting the connection from the server side closes the browser's socket.
        assert viser_compat.drop_connection(viser_server, client)
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                socket.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1011


def test_a_gone_connection_reads_as_none(viser_server) -> None:
    assert viser_compat.drop_connection(viser_server, _Client(10**6)) is False
    assert viser_compat.websocket_request_path(viser_server, _Client(10**6)) is None
    assert viser_compat.websocket_query_param(viser_server, _Client(10**6), "handoff") is None


def test_connection_guard_caps_waiting_sockets_and_closes_idle_ones(viser_server) -> None:
    # Idle long enough that none is timed out before the caps are checked (opening the sockets
    # and the first waits take a while on a busy machine); the last wait outlasts it.
    limits = viser_compat.ConnectionLimits(per_address=3, total=5, idle_seconds=5.0)
    guard = viser_compat.ConnectionGuard(viser_server, limits)
    with SilentSockets(viser_server.get_port()) as flood:
        flood.open(6, ["127.0.0.2"], speak=True)
        wait_until(lambda: guard.closed >= 3, 10.0, 0.02, "the per-address cap")
        assert guard.waiting_from("127.0.0.2") == 3
        flood.open(4, ["127.0.0.3", "127.0.0.4"], speak=False)
        wait_until(lambda: guard.closed >= 5, 10.0, 0.02, "the total cap")
        assert guard.waiting <= 5
        wait_until(lambda: flood.closed_by_server() == 10, 45.0, 0.05, "the idle ones closed")
        assert guard.waiting == 0


def test_an_admitted_connection_is_never_closed_by_the_guard(viser_server) -> None:
    # Idle long enough that the first connection is admitted before it could time out on a busy machine.
    limits = viser_compat.ConnectionLimits(per_address=1, total=1, idle_seconds=5.0)
    guard = viser_compat.ConnectionGuard(viser_server, limits)
    live = viser_server._websock_server._live_connections
    url = f"ws://127.0.0.1:{viser_server.get_port()}/"
    with connect(url, subprotocols=[f"viser-v{viser.__version__}"], proxy=None) as socket:
        ids = wait_until(lambda: list(live), 10.0, 0.02, "viser to register the connection")
        guard.admit(_Client(ids[0]))
        wait_until(lambda: guard.waiting == 0, 10.0, 0.02, "the connection admitted")
        # A newcomer from the same address is the one waiting now, and is closed when idle.
        with connect(url, subprotocols=[f"viser-v{viser.__version__}"], proxy=None) as other:
            with pytest.raises(ConnectionClosed):
                while True:
                    other.recv(timeout=30)  # closed once idle (5 s)
        socket.ping().wait(5)  # the admitted one still answers
        assert ids[0] in live
