"""The one place that touches viser's private internals (tested by tests/browser/test_viser_compat.py).

viser's public API does not show the server which URL a browser opened, but the client connects
its websocket to whatever `?websocket=` names, so the study hand-off puts a one-time ticket in
that websocket URL (`ws://host:port/?ticket=...`) and we read it back from the live connection's
HTTP request path. Supported viser: SUPPORTED_VISER (also pinned in pyproject.toml).
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

import viser

SUPPORTED_VISER = (">=1.1.1", "<1.2")
TESTED_VISER_VERSIONS = ("1.1.1",)


def websocket_request_path(server: viser.ViserServer, client: viser.ClientHandle) -> str | None:
    """The HTTP path (with query string) of the client's websocket handshake, e.g.
    '/?ticket=abc', or None when the connection is already gone."""
    live_connections = server._websock_server._live_connections  # private: see module docstring
    connection = live_connections.get(client.client_id)
    if connection is None:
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
    import asyncio

    websock_server = server._websock_server  # private: see module docstring
    connection = websock_server._live_connections.get(client.client_id)
    loop = websock_server._background_event_loop
    if connection is None or loop is None:
        return False
    asyncio.run_coroutine_threadsafe(connection.close(code=1011, reason="connection lost"), loop)
    return True
