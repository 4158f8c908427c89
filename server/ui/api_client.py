"""The viser app's client of the participant REST API (docs/rest-api.md). All validation and
idempotency live in the REST server; this module only speaks HTTP and sorts failures into
"try again later" (ApiUnavailable) and "the server said no" (ApiRejected)."""

from __future__ import annotations

from typing import Any

import httpx

from server.handoffs import Handoff

RETRYABLE_STATUS = {502, 503, 504}
RETRY_DELAYS = (0.5, 1.0, 2.0, 4.0)


def retry_delay(attempt: int) -> float:
    """The one back-off of the 3D app while the REST API is unavailable: 0.5, 1, 2 s, then every 4 s."""
    return RETRY_DELAYS[min(attempt, len(RETRY_DELAYS) - 1)]


class ApiUnavailable(Exception):
    """The API could not be reached or is temporarily unavailable: retry, lose nothing."""


class ApiRejected(Exception):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


def call_api(http: httpx.Client, method: str, path: str, body: dict | None = None, headers: dict | None = None) -> Any:
    try:
        response = http.request(method, path, json=body, headers=headers)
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


class ParticipantApi:
    """Participant endpoints for one bearer token. The httpx client (connection pool) is shared by
    all participants of one viser app."""

    def __init__(self, http: httpx.Client, token: str) -> None:
        self._http = http
        self._headers = {"Authorization": f"Bearer {token}"}

    def _call(self, method: str, path: str, body: dict | None = None) -> Any:
        return call_api(self._http, method, path, body, self._headers)

    def me(self) -> dict:
        return self._call("GET", "/api/participant/me")

    def next_scene(self) -> dict:
        return self._call("GET", "/api/participant/scenes/next")

    def scene(self, scene_id: str) -> dict:
        return self._call("GET", f"/api/participant/scenes/{scene_id}")

    def save_draft(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        return self._call("PUT", f"/api/participant/scenes/{scene_id}/draft", {"seq": seq, "placements": placements})

    def submit(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        return self._call("POST", f"/api/participant/scenes/{scene_id}/submit", {"seq": seq, "placements": placements})

    def finish(self) -> dict:
        return self._call("POST", "/api/participant/finish")


def redeem_handoff(http: httpx.Client, kind: str, ticket: str) -> Handoff | None:
    """The study and token a one-time ticket was issued for (server/handoffs.py), or None for an
    unknown, used or expired ticket."""
    try:
        return Handoff(**call_api(http, "POST", "/api/handoff/redeem", {"kind": kind, "ticket": ticket}))
    except ApiRejected as error:
        if error.status in (404, 422):
            return None
        raise


def make_http_client(api_base_url: str) -> httpx.Client:
    """The connection pool all tabs of one viser app share."""
    return httpx.Client(
        base_url=api_base_url.rstrip("/"),
        timeout=httpx.Timeout(10.0, connect=3.0),
        limits=httpx.Limits(max_connections=64, max_keepalive_connections=32),
    )
