"""The viser app's client of the participant REST API (docs/rest-api.md). All validation and
idempotency live in the REST server; this module only speaks HTTP and sorts failures into
"try again later" (ApiUnavailable) and "the server said no" (ApiRejected)."""

from __future__ import annotations

from typing import Any

import httpx

RETRYABLE_STATUS = {502, 503, 504}


class ApiUnavailable(Exception):
    """The API could not be reached or is temporarily unavailable: retry, lose nothing."""


class ApiRejected(Exception):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


class ParticipantApi:
    """Participant endpoints for one bearer token. The httpx client (connection pool) is shared by
    all participants of one viser app."""

    def __init__(self, http: httpx.Client, token: str) -> None:
        self._http = http
        self._headers = {"Authorization": f"Bearer {token}"}

    def _call(self, method: str, path: str, body: dict | None = None) -> Any:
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


def make_http_client(api_base_url: str) -> httpx.Client:
    return httpx.Client(
        base_url=api_base_url.rstrip("/"),
        timeout=httpx.Timeout(10.0, connect=3.0),
        limits=httpx.Limits(max_connections=50, max_keepalive_connections=20),
    )
