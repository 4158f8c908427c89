"""The one place that touches viser's private internals (tested by tests/browser/test_viser_compat.py).

- viser's public API does not show the server which URL a browser opened, but the client connects
  its websocket to whatever `?websocket=` names, so the study hand-off puts a one-time ticket in
  that websocket URL (`ws://host:port/?ticket=...`) and we read it back from the live connection's
  HTTP request path.
- viser's `local_storage.get_item` blocks a thread until the browser answers; a client that never
  answers would hold that thread, so `request_local_storage` asks without waiting.
- viser accepts any number of websocket connections and keeps silent ones open; `ConnectionGuard`
  caps and times out those not yet admitted, on viser's own event loop.
- viser binds its port with no socket options; `share_port` makes it bind with SO_REUSEPORT, so
  `tidysim serve --ui-workers N` runs N viser processes on one port (tests/reliability/test_ui_workers.py).
- viser serves its page and files from the websocket server's `process_request` and sets only
  content headers; `send_headers` adds response headers (server/ui/csp.py: the
  Content-Security-Policy) through the server's `process_response`, which viser leaves unused.
- viser does not export the types of two handles its GUI API returns (`gui.add_modal`,
  `gui.add_progress_bar`): `GuiModalHandle` and `GuiProgressBarHandle` name them for annotations.

Supported viser: SUPPORTED_VISER (also pinned in pyproject.toml).
"""

from __future__ import annotations

import asyncio
import secrets
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server as websockets_server  # the name viser's _infra calls
from viser import _gui_handles, _messages  # private: see module docstring
from viser.infra import WebsockClientConnection
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

SUPPORTED_VISER = (">=1.1.1", "<1.2")
TESTED_VISER_VERSIONS = ("1.1.1",)

GuiModalHandle = _gui_handles.GuiModalHandle
GuiProgressBarHandle = _gui_handles.GuiProgressBarHandle


def websocket_request_path(server: viser.ViserServer, client: viser.ClientHandle) -> str | None:
    """The HTTP path (with query string) of the client's websocket handshake, e.g.
    '/?ticket=abc', or None when the connection is already gone."""
    live_connections = server._websock_server._live_connections  # private: see module docstring
    connection = live_connections.get(client.client_id)
    if connection is None or connection.request is None:  # (a live connection has done its handshake)
        return None
    return connection.request.path


def websocket_query_param(server: viser.ViserServer, client: viser.ClientHandle, name: str) -> str | None:
    path = websocket_request_path(server, client)
    if path is None:
        return None
    values = parse_qs(urlsplit(path).query).get(name)
    return values[0] if values else None


def drop_connection(server: viser.ViserServer, client: viser.ClientHandle) -> bool:
    """Cut one client's websocket from the server side, as a network failure would (the
    browser's viser client then reconnects by itself). For tests and benchmarks of the
    reconnect path. False when the connection is already gone."""
    websock_server = server._websock_server  # private: see module docstring
    connection = websock_server._live_connections.get(client.client_id)
    loop = websock_server._background_event_loop
    if connection is None or loop is None:
        return False
    asyncio.run_coroutine_threadsafe(connection.close(code=1011, reason="connection lost"), loop)
    return True


_SERVE_OPTIONS: dict[str, Any] = {}  # keyword arguments added to every viser server's `serve`


def _serve_with(**options: Any) -> None:
    """Add keyword arguments to the `websockets.asyncio.server.serve` call of every viser server
    this process starts from now on. viser looks that name up at call time (viser/infra/_infra.py)
    and passes neither socket options nor `process_response`; its own arguments win."""

    _SERVE_OPTIONS.update(options)
    if getattr(websockets_server.serve, "_tidysim_wrapped", False):
        return
    original = websockets_server.serve

    def serve(*args: Any, **kwargs: Any) -> Any:
        return original(*args, **{**_SERVE_OPTIONS, **kwargs})

    serve._tidysim_wrapped = True  # type: ignore[attr-defined]  # a mark on a function object
    websockets_server.serve = serve  # type: ignore[misc, assignment]  # websockets' class replaced by a wrapper


def share_port() -> None:
    """Let several processes listen on one 3D-app port (SO_REUSEPORT: the kernel spreads new
    connections over them): viser's listening socket is opened with `reuse_port=True`."""
    _serve_with(reuse_port=True)


def send_headers(headers_for: Callable[[object], dict[str, str]], port: int | None = None) -> None:
    """Every HTTP answer (its page, its files, its 404s; not the websocket upgrade) of the viser
    server listening on `port` carries `headers_for(request)`; `port` None: of every server with
    none of its own. `request` is the websockets Request (`.path`, `.headers`). A later call for
    the same port replaces the function, also for a running server; other servers keep theirs."""
    _headers_for[port] = headers_for
    _serve_with(process_response=_add_headers)


def forget_headers(port: int | None) -> None:
    """A stopped server's headers: a later server on the same port number has its own."""
    _headers_for.pop(port, None)


_headers_for: dict[int | None, Callable[[object], dict[str, str]]] = {}


def _add_headers(connection: ServerConnection, request: Request, response: Response) -> None:
    if getattr(response, "status_code", 101) == 101:
        return
    local = getattr(connection, "local_address", None)  # (host, port, ...) of the listening socket
    headers_for = _headers_for.get(local[1] if local else None) or _headers_for.get(None)
    for name, value in (headers_for(request) if headers_for else {}).items():
        response.headers[name] = value


def request_local_storage(client: viser.ClientHandle, key: str, on_value: Callable[[str | None], object]) -> None:
    """Ask the browser for a localStorage value without waiting for it (viser's public
    `get_item` blocks a thread until the browser answers, which a silent client never does).
    `on_value` runs on viser's event loop when the answer arrives (None: absent or unreadable),
    so it must hand any real work to a thread (what it returns is ignored); it never runs for a
    browser that does not answer."""

    request_uuid = secrets.token_hex(16)
    connection = client._websock_connection  # private: see module docstring

    def answered(_client_id: int, message: _messages.LocalStorageGetItemResponseMessage) -> None:
        if message.request_uuid != request_uuid:
            return
        connection.unregister_handler(_messages.LocalStorageGetItemResponseMessage, answered)
        on_value(message.value if message.error is None else None)

    connection.register_handler(_messages.LocalStorageGetItemResponseMessage, answered)
    connection.queue_message(_messages.LocalStorageGetItemRequestMessage(key=key, request_uuid=request_uuid))
    client.flush()


@dataclass(frozen=True)
class ConnectionLimits:
    """How many websocket connections may wait to be admitted (a redeemed ticket or a known
    token), per remote address and in total, and for how long. Admitted connections are not
    counted. Over a limit the *oldest* waiting connection is closed, so a flood cannot keep a
    newly arriving participant out; viser's browser client reconnects by itself if it was a
    real one."""

    per_address: int = 8
    total: int = 64
    idle_seconds: float = 20.0


class ConnectionGuard:
    """Caps and times out websocket connections that have not been admitted. Runs on viser's
    event loop (connect / disconnect callbacks of its websocket server), so it costs no thread
    however many sockets are opened."""

    CLOSE_CODE = 1013  # "try again later"

    def __init__(self, server: viser.ViserServer, limits: ConnectionLimits) -> None:
        self.limits = limits
        self._websock = server._websock_server  # private: see module docstring
        loop = self._websock._background_event_loop
        if loop is None:  # viser's server thread sets it before ViserServer() returns
            raise RuntimeError("viser's websocket server has no event loop: it is not running")
        self._loop = loop
        self._waiting: OrderedDict[int, tuple[str, asyncio.TimerHandle]] = OrderedDict()
        self.closed = 0  # connections this guard has closed (for tests and benchmarks)
        self._websock.on_client_connect(self._opened)
        self._websock.on_client_disconnect(self._gone)

    @property
    def waiting(self) -> int:
        return len(self._waiting)

    def waiting_from(self, address: str) -> int:
        return sum(1 for a, _ in list(self._waiting.values()) if a == address)

    def admit(self, client: viser.ClientHandle) -> None:
        """The connection belongs to a known participant or rater: no limit applies any more."""
        self._loop.call_soon_threadsafe(self._forget, client.client_id)

    async def _opened(self, connection: WebsockClientConnection) -> None:
        client_id = connection.client_id
        live = self._websock._live_connections.get(client_id)
        remote = getattr(live, "remote_address", None)
        address = str(remote[0]) if remote else ""
        timer = self._loop.call_later(self.limits.idle_seconds, self._close, client_id)
        self._waiting[client_id] = (address, timer)
        same_address = [cid for cid, (a, _) in self._waiting.items() if a == address]
        if len(same_address) > self.limits.per_address:
            self._close(same_address[0])
        if len(self._waiting) > self.limits.total:
            self._close(next(iter(self._waiting)))

    async def _gone(self, connection: WebsockClientConnection) -> None:
        self._forget(connection.client_id)

    def _forget(self, client_id: int) -> None:
        entry = self._waiting.pop(client_id, None)
        if entry is not None:
            entry[1].cancel()

    def _close(self, client_id: int) -> None:
        self._forget(client_id)
        live = self._websock._live_connections.get(client_id)
        if live is None:
            return
        self.closed += 1
        # A silent peer never answers the closing handshake: drop the TCP connection at once.
        live.transport.abort()
