"""The URL vocabulary shared by the REST app, the 3D app and the CLI: where each link leads and
the query parameters the 3D app reads from its websocket URL. No web framework, no database.

A participant's tab reaches the 3D app as `viser_link(ui_base, HANDOFF_PARAM, "<study>.<ticket>")`
inside the frame page's fragment (`frame_link`); a rater's with RATER_PARAM, a researcher's
preview with PREVIEW_PARAM. Fragments are never sent to a server.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import quote, urlsplit

HANDOFF_PARAM = "handoff"  # websocket URL query parameter of a participant's tab: "<study>.<ticket>"
RATER_PARAM = "rate"  # websocket URL query parameter of a rater's tab: "<ticket>"
PREVIEW_PARAM = "preview"  # websocket URL query parameter of a 3D preview: "<ticket>"
# websocket URL query parameter the frame page (static/simulator.js) adds: the 3D app's window in
# CSS pixels, "<width>x<height>", so the first scene is framed for the canvas it will have docked
VIEW_PARAM = "view"
_running_ui_ports: list[int] = []


@dataclass(frozen=True)
class Handoff:
    """What a redeemed one-time ticket hands to the 3D app (server/handoffs.py)."""

    study: str
    token: str


def remember_running_ui(port: int) -> None:
    _running_ui_ports.append(port)


def forget_running_ui(port: int) -> None:
    if port in _running_ui_ports:
        _running_ui_ports.remove(port)


def ui_base_url(scheme: str, hostname: str | None, ui_public_url: str | None, ui_port: int) -> str:
    """Where people reach the 3D app: the configured URL, else the host name the request came to
    (`scheme`, `hostname`) with the port of the running viser app."""
    if ui_public_url:
        return ui_public_url.rstrip("/")
    port = _running_ui_ports[-1] if _running_ui_ports else ui_port
    host = hostname or "127.0.0.1"
    if ":" in host:
        host = f"[{host}]"
    return f"{scheme}://{host}:{port}"


def rater_link(base: str, token: str) -> str:
    """A rater's link: the token in the fragment, which browsers never send to a server."""
    return f"{base}/rate#{token}"


def viser_link(ui_base: str, param: str, value: str) -> str:
    """The 3D app's URL carrying `param=value` inside its `?websocket=` URL (see viser_compat)."""
    parts = urlsplit(ui_base)
    ws_scheme = "wss" if parts.scheme == "https" else "ws"
    websocket = f"{ws_scheme}://{parts.netloc}{parts.path.rstrip('/')}/?{param}={quote(value, safe='.')}"
    return f"{ui_base}/?websocket={quote(websocket, safe='')}"


def frame_link(frame_path: str, viser_url: str) -> str:
    """The frame page with the 3D app's one-time URL in its fragment."""
    return f"{frame_path}#{quote(viser_url, safe='')}"
