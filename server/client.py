"""One client of the REST API (docs/rest-api.md) for every journey that speaks it: a participant's
(enrol, arrange the study's scenes, finish), a rater's (rate the items, submit) and a researcher's
(studies, export, `POST /predict`). `tidysim simulate`, simulated raters, the 3D app
(server/ui/api_client.py) and examples/robot_client.py all call the API through it.

It only speaks HTTP and sorts failures into "try again later" (ApiUnavailable: the server could
not be reached, or answered 502 / 503 / 504) and "the server said no" (ApiRejected: any other 4xx
or 5xx, with the status and the answer's `detail`). It imports nothing else of TidySim, so a
robot's computer needs only httpx and this file.

    with Client.connect("http://127.0.0.1:8000", token=key) as tidysim:  # a running server
        tidysim.predict({"study": "demo", "examples": [...], "target": {...}})

    with Client.in_process(create_app(settings)) as tidysim:  # the app itself, no socket
        enrolled = tidysim.enrol("demo", "P01")
        participant = tidysim.with_token(enrolled["token"])

In-process calls go through Starlette's TestClient: the app's ASGI interface, so every request
passes the same middleware, validation and handlers as one over the network, on an event loop in
a thread of its own (so it works whether or not the calling thread already runs a loop).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, cast

import httpx

RETRYABLE_STATUS = frozenset({502, 503, 504})


class ApiUnavailable(Exception):
    """The API could not be reached or is temporarily unavailable: retry, lose nothing."""


class ApiRejected(Exception):
    """The API answered with an error: `status`, its `detail`, and `retry_after` (seconds) when
    the answer said how long to wait (a 429)."""

    def __init__(self, status: int, detail: Any, retry_after: float | None = None) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail
        self.retry_after = retry_after


class HttpResponse(Protocol):
    """What the client reads of an answer (httpx.Response, or httpx2's)."""

    @property
    def status_code(self) -> int: ...
    @property
    def headers(self) -> Mapping[str, str]: ...
    @property
    def text(self) -> str: ...
    @property
    def content(self) -> bytes: ...
    def json(self) -> Any: ...


class HttpSession(Protocol):
    """What the client needs of an HTTP session: httpx.Client, or Starlette's TestClient (a
    client of the same API, built on httpx or its successor httpx2, whichever is installed)."""

    def request(self, method: str, url: str, *, json: Any = ..., params: Any = ..., headers: Any = ...) -> HttpResponse: ...


class Client:
    """The REST API for one bearer token (a participant's, a rater's or a researcher's key; none
    for enrolment without a key and the hand-off redeem). `with_token` gives a client of the same
    session (one connection pool) for another token."""

    def __init__(self, http: HttpSession, token: str | None = None) -> None:
        self._http = http
        self._headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._owned: Any = None  # the session this client opened, closed by close()

    @classmethod
    def connect(cls, base_url: str, token: str | None = None, timeout: float = 30.0) -> Client:
        """A client of the server at `base_url`, with a connection pool of its own (close() or
        `with` closes it)."""
        http = httpx.Client(base_url=base_url.rstrip("/"), timeout=timeout)
        client = cls(http, token)
        client._owned = http
        return client

    @classmethod
    def in_process(cls, app: Any, token: str | None = None) -> Client:
        """A client of an ASGI app in this process (Starlette's TestClient, one event-loop thread
        for the client's lifetime)."""
        from starlette.testclient import TestClient  # noqa: PLC0415 a robot's client needs httpx only; starlette just in process

        http = TestClient(app, base_url="http://tidysim.local")
        http.__enter__()
        client = cls(http, token)
        client._owned = http
        return client

    def with_token(self, token: str | None) -> Client:
        """A client of the same session for another bearer token (closing it closes nothing)."""
        return type(self)(self._http, token)

    def close(self) -> None:
        if self._owned is not None:
            owned, self._owned = self._owned, None
            owned.__exit__(None, None, None)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- HTTP ---------------------------------------------------------------------------------

    def send(self, method: str, path: str, body: dict | None = None, params: dict | None = None) -> HttpResponse:
        """The answer to one request; raises ApiUnavailable or ApiRejected for an error."""
        try:
            response = self._http.request(method, path, json=body, params=params, headers=self._headers)
        except httpx.TransportError as error:
            raise ApiUnavailable(str(error) or type(error).__name__) from error
        if response.status_code in RETRYABLE_STATUS:
            raise ApiUnavailable(f"HTTP {response.status_code}")
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail")
            except (ValueError, AttributeError):
                detail = response.text
            raise ApiRejected(response.status_code, detail, _seconds(response.headers.get("Retry-After")))
        return response

    def call(self, method: str, path: str, body: dict | None = None, params: dict | None = None) -> Any:
        """The JSON answer to one request."""
        return self.send(method, path, body, params).json()

    def _object(self, method: str, path: str, body: dict | None = None) -> dict[str, Any]:
        """The answer of a route that answers with a JSON object."""
        return cast(dict[str, Any], self.call(method, path, body))

    # --- participant --------------------------------------------------------------------------

    def enrol(self, study: str, external_id: str | None = None, consent: bool = True, simulated: bool = False) -> dict[str, Any]:
        """`{"participant_id", "token", "study"}`. Marking the participant simulated takes a
        researcher key of the study as this client's token."""
        body: dict[str, Any] = {"external_id": external_id, "consent": consent}
        if simulated:
            body["simulated"] = True
        return self._object("POST", f"/api/studies/{study}/enrol", body)

    def redeem(self, kind: str, ticket: str) -> dict[str, Any] | None:
        """`{"study", "token"}` of a one-time hand-off ticket, or None for an unknown, used or
        expired ticket."""
        try:
            return self._object("POST", "/api/handoff/redeem", {"kind": kind, "ticket": ticket})
        except ApiRejected as error:
            if error.status in (404, 422):
                return None
            raise

    def me(self) -> dict[str, Any]:
        return self._object("GET", "/api/participant/me")

    def next_scene(self) -> dict[str, Any]:
        return self._object("GET", "/api/participant/scenes/next")

    def scene(self, scene_id: str) -> dict[str, Any]:
        return self._object("GET", f"/api/participant/scenes/{scene_id}")

    def save_draft(self, scene_id: str, seq: int, placements: list[dict]) -> dict[str, Any]:
        return self._object("PUT", f"/api/participant/scenes/{scene_id}/draft", {"seq": seq, "placements": placements})

    def submit(self, scene_id: str, seq: int, placements: list[dict]) -> dict[str, Any]:
        return self._object("POST", f"/api/participant/scenes/{scene_id}/submit", {"seq": seq, "placements": placements})

    def finish(self) -> dict[str, Any]:
        return self._object("POST", "/api/participant/finish")

    # --- rater --------------------------------------------------------------------------------

    def items(self) -> dict[str, Any]:
        return self._object("GET", "/api/rater/items")

    def rate(self, item_id: str, seq: int, rating: float) -> dict[str, Any]:
        return self._object("PUT", f"/api/rater/items/{item_id}", {"seq": seq, "rating": rating})

    def submit_ratings(self) -> dict[str, Any]:
        return self._object("POST", "/api/rater/submit")

    # --- researcher ---------------------------------------------------------------------------

    def study(self, name: str) -> dict[str, Any]:
        return self._object("GET", f"/api/studies/{name}")

    def create_study(self, name: str, title: str, scenes: list[str]) -> dict[str, Any]:
        return self._object("POST", "/api/studies", {"name": name, "title": title, "scenes": scenes})

    def export(self, study: str, format: str = "json") -> bytes:
        """The study's dataset as the server exports it (the bytes of `tidysim export`)."""
        return self.send("GET", f"/api/studies/{study}/export", params={"format": format}).content

    def predict(self, body: dict) -> dict[str, Any]:
        """`POST /predict`: a pose per object still to place (docs/rest-api.md)."""
        return self._object("POST", "/predict", body)


def _seconds(retry_after: str | None) -> float | None:
    """A Retry-After header given in seconds (the API's form), else None."""
    try:
        return float(retry_after) if retry_after else None
    except ValueError:
        return None
