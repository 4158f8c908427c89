"""The REST API called in-process, for CLI commands that act as a client does (`tidysim simulate`,
simulated raters): httpx over the app's ASGI interface (`httpx.ASGITransport`), so every request
goes through the same middleware, validation and handlers as one over the network.

    with ApiClient(create_app(settings)) as client:
        client.get("/api/participant/me", headers=...)  # an httpx.Response
"""

from __future__ import annotations

from functools import partial
from typing import Any

import httpx
from anyio.from_thread import start_blocking_portal
from starlette.types import ASGIApp


class ApiClient:
    """A synchronous client of an ASGI app: httpx.AsyncClient calls run on an event loop in a
    thread of its own (anyio's blocking portal, as Starlette's TestClient does), so it works
    whether or not the calling thread already runs a loop (httpx's own synchronous Client has no
    ASGI transport)."""

    def __init__(self, app: ASGIApp, base_url: str = "http://tidysim.local") -> None:
        self._portal_context = start_blocking_portal()
        self._portal = self._portal_context.__enter__()
        self._client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=base_url, timeout=60.0)

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self._portal.call(partial(self._client.request, method, url, **kwargs))

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def put(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("PUT", url, **kwargs)

    def close(self) -> None:
        try:
            self._portal.call(self._client.aclose)
        finally:
            self._portal_context.__exit__(None, None, None)

    def __enter__(self) -> ApiClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
