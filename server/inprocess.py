"""The REST API called in-process, for CLI commands that act as a client does (`tidysim simulate`,
simulated raters): httpx over the app's ASGI interface (`httpx.ASGITransport`), so every request
goes through the same middleware, validation and handlers as one over the network.

    with ApiClient(create_app(settings)) as client:
        client.get("/api/participant/me", headers=...)  # an httpx.Response
"""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
from starlette.types import ASGIApp


class ApiClient:
    """A synchronous client of an ASGI app: httpx.AsyncClient calls run on one private event
    loop (httpx's own synchronous Client has no ASGI transport)."""

    def __init__(self, app: ASGIApp, base_url: str = "http://tidysim.local") -> None:
        self._loop = asyncio.Runner()
        self._client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=base_url, timeout=60.0)

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self._loop.run(self._client.request(method, url, **kwargs))

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def put(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("PUT", url, **kwargs)

    def close(self) -> None:
        self._loop.run(self._client.aclose())
        self._loop.close()

    def __enter__(self) -> ApiClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
