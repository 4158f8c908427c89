"""The 3D views' client of the REST API (docs/rest-api.md): the participant and rater endpoints
and the hand-off redeem. All validation and idempotency live in the REST server; this module only
speaks HTTP, sorts failures into "try again later" (ApiUnavailable) and "the server said no"
(ApiRejected), and holds the one retry policy of the 3D app (`retrying`, tenacity)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

import httpx
from tenacity import Retrying, retry_if_exception_type, wait_exponential

from server.handoffs import Handoff

RETRYABLE_STATUS = {502, 503, 504}
# While the REST API is unavailable: wait 0.5, 1, 2 s, then every 4 s.
BACKOFF = wait_exponential(multiplier=0.5, max=4.0)

T = TypeVar("T")


class ApiUnavailable(Exception):
    """The API could not be reached or is temporarily unavailable: retry, lose nothing."""


class ApiRejected(Exception):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


def retrying(stopped: Callable[[], bool] = lambda: False, on_retry: Callable[[], None] = lambda: None,
             sleep: Callable[[float], Any] = time.sleep) -> Retrying:
    """The one retry policy of the 3D app: retry on ApiUnavailable with BACKOFF until the call
    answers or `stopped()`, then re-raise the last ApiUnavailable. `on_retry` runs before each
    wait; `sleep` may return early (a view closing)."""
    return Retrying(retry=retry_if_exception_type(ApiUnavailable), wait=BACKOFF,
                    stop=lambda _state: stopped(), before_sleep=lambda _state: on_retry(), sleep=sleep,
                    reraise=True)


def until_reachable(call: Callable[[], T], stopped: Callable[[], bool],
                    on_retry: Callable[[], None] = lambda: None) -> T | None:
    """`call()` under `retrying`; None when stopped before the API answered. ApiRejected propagates."""
    if stopped():
        return None
    try:
        return retrying(stopped, on_retry)(call)
    except ApiUnavailable:
        return None


class RestClient:
    """The REST API as a 3D view speaks it, for one bearer token (a participant's or a rater's;
    none for the hand-off redeem). The httpx client (connection pool) is shared by all views of
    one viser app (make_http_client)."""

    def __init__(self, http: httpx.Client, token: str | None = None) -> None:
        self._http = http
        self._headers = {"Authorization": f"Bearer {token}"} if token else {}

    def call(self, method: str, path: str, body: dict | None = None) -> Any:
        try:
            response = self._http.request(method, path, json=body, headers=self._headers)
        except httpx.TransportError as error:
            raise ApiUnavailable(str(error)) from error
        if response.status_code in RETRYABLE_STATUS:
            raise ApiUnavailable(f"HTTP {response.status_code}")
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail")
            except ValueError:
                detail = response.text
            raise ApiRejected(response.status_code, detail)
        return response.json()

    def redeem_handoff(self, kind: str, ticket: str) -> Handoff | None:
        """The study and token a one-time ticket was issued for (server/handoffs.py), or None for
        an unknown, used or expired ticket."""
        try:
            return Handoff(**self.call("POST", "/api/handoff/redeem", {"kind": kind, "ticket": ticket}))
        except ApiRejected as error:
            if error.status in (404, 422):
                return None
            raise

    # --- participant ----------------------------------------------------------------------------

    def me(self) -> dict:
        return self.call("GET", "/api/participant/me")

    def next_scene(self) -> dict:
        return self.call("GET", "/api/participant/scenes/next")

    def scene(self, scene_id: str) -> dict:
        return self.call("GET", f"/api/participant/scenes/{scene_id}")

    def save_draft(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        return self.call("PUT", f"/api/participant/scenes/{scene_id}/draft", {"seq": seq, "placements": placements})

    def submit(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        return self.call("POST", f"/api/participant/scenes/{scene_id}/submit", {"seq": seq, "placements": placements})

    def finish(self) -> dict:
        return self.call("POST", "/api/participant/finish")

    # --- rater ----------------------------------------------------------------------------------

    def items(self) -> dict:
        return self.call("GET", "/api/rater/items")

    def rate(self, item_id: str, seq: int, rating: float) -> dict:
        return self.call("PUT", f"/api/rater/items/{item_id}", {"seq": seq, "rating": rating})

    def submit_ratings(self) -> dict:
        return self.call("POST", "/api/rater/submit")


def make_http_client(api_base_url: str) -> httpx.Client:
    """The connection pool all tabs of one viser app share."""
    return httpx.Client(
        base_url=api_base_url.rstrip("/"),
        timeout=httpx.Timeout(10.0, connect=3.0),
        limits=httpx.Limits(max_connections=64, max_keepalive_connections=32),
    )
