"""The 3D views' client of the REST API (docs/rest-api.md): the participant and rater endpoints
and the hand-off redeem, through the API's one client (server/client.py), which sorts failures
into "try again later" (ApiUnavailable) and "the server said no" (ApiRejected). All validation
and idempotency live in the REST server; this module adds the one retry policy of the 3D app
(`retrying`, tenacity) and the connection pool its views share."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

import httpx
from tenacity import Retrying, retry_if_exception_type, wait_exponential

from server.client import ApiRejected, ApiUnavailable, Client
from server.links import Handoff

__all__ = ["ApiRejected", "ApiUnavailable", "RestClient", "make_http_client", "retrying", "until_reachable"]

# While the REST API is unavailable: wait 0.5, 1, 2 s, then every 4 s.
BACKOFF = wait_exponential(multiplier=0.5, max=4.0)

T = TypeVar("T")


def retrying(
    stopped: Callable[[], bool] = lambda: False,
    on_retry: Callable[[], None] = lambda: None,
    sleep: Callable[[float], Any] = time.sleep,
) -> Retrying:
    """The one retry policy of the 3D app: retry on ApiUnavailable with BACKOFF until the call
    answers or `stopped()`, then re-raise the last ApiUnavailable. `on_retry` runs before each
    wait; `sleep` may return early (a view closing)."""
    return Retrying(
        retry=retry_if_exception_type(ApiUnavailable),
        wait=BACKOFF,
        stop=lambda _state: stopped(),
        before_sleep=lambda _state: on_retry(),
        sleep=sleep,
        reraise=True,
    )


def until_reachable(call: Callable[[], T], stopped: Callable[[], bool], on_retry: Callable[[], None] = lambda: None) -> T | None:
    """`call()` under `retrying`; None when stopped before the API answered. ApiRejected propagates."""
    if stopped():
        return None
    try:
        return retrying(stopped, on_retry)(call)
    except ApiUnavailable:
        return None


class RestClient(Client):
    """The REST API as a 3D view speaks it, for one bearer token (a participant's or a rater's;
    none for the hand-off redeem): server/client.py's calls of the participant and rater
    journeys. The httpx client (connection pool) is shared by all views of one viser app
    (make_http_client)."""

    def redeem_handoff(self, kind: str, ticket: str) -> Handoff | None:
        """The study and token a one-time ticket was issued for (server/handoffs.py), or None for
        an unknown, used or expired ticket."""
        found = self.redeem(kind, ticket)
        return None if found is None else Handoff(**found)


def make_http_client(api_base_url: str) -> httpx.Client:
    """The connection pool all tabs of one viser app share."""
    return httpx.Client(
        base_url=api_base_url.rstrip("/"),
        timeout=httpx.Timeout(10.0, connect=3.0),
        limits=httpx.Limits(max_connections=64, max_keepalive_connections=32),
    )
