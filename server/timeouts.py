"""Read deadlines for the REST server's connections. uvicorn times out idle keep-alive
connections only: a client that connects and sends nothing, or sends its headers or body a byte
at a time, would hold its connection (and file descriptor) for ever. Here a request's
headers must arrive within `header_timeout` of the connection opening (or of its first byte on a
kept-alive connection) and its body within `body_timeout` of the headers; else the server
answers 408 if it can and closes the connection. In front of a reverse proxy set the proxy's
own limits too (docs/running-a-study.md)."""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from server.config import Settings

_TIMED_OUT = b"request not received in time\n"
_408 = (
    b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\nconnection: close\r\n"
    b"content-length: " + str(len(_TIMED_OUT)).encode() + b"\r\n\r\n" + _TIMED_OUT
)


class ReadDeadlineProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a header and a body read deadline (class attributes,
    set per server by `protocol_for`)."""

    header_timeout = 10.0
    body_timeout = 30.0
    _deadline: asyncio.TimerHandle | None = None

    def _arm(self, seconds: float) -> None:
        self._disarm()
        self._deadline = self.loop.call_later(seconds, self._timed_out)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _timed_out(self) -> None:
        self._deadline = None
        if self.cycle is None or not self.cycle.response_started:
            self.transport.write(_408)
        self.transport.close()  # the app waiting for the body gets http.disconnect

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]  # uvicorn's signature: it narrows asyncio's BaseTransport
        super().connection_made(transport)
        self._arm(self.header_timeout)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm(self.header_timeout)

    def on_headers_complete(self) -> None:
        self._arm(self.body_timeout)
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        self._disarm()
        super().on_message_complete()

    def handle_websocket_upgrade(self) -> None:
        self._disarm()
        super().handle_websocket_upgrade()


def protocol_for(settings: Settings) -> type[ReadDeadlineProtocol]:
    return type(
        "ReadDeadlineProtocol",
        (ReadDeadlineProtocol,),
        {"header_timeout": settings.header_timeout, "body_timeout": settings.body_timeout},
    )


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """What every uvicorn server of the REST app is started with."""
    return {"http": protocol_for(settings), "timeout_keep_alive": settings.keep_alive_timeout}
