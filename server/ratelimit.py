"""A small in-process rate limit for enrolment (per client address, sliding one-minute window)."""

from __future__ import annotations

import threading
import time
from collections import defaultdict, deque

from fastapi import HTTPException, Request, status


class SlidingWindowLimiter:
    def __init__(self, per_minute: int) -> None:
        self.per_minute = per_minute
        self._hits: dict[str, deque[float]] = defaultdict(deque)
        self._lock = threading.Lock()

    def allow(self, key: str, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        with self._lock:
            if len(self._hits) > self.MAX_CLIENTS:
                self._forget_idle(now)
            hits = self._hits[key]
            while hits and hits[0] <= now - 60.0:
                hits.popleft()
            if len(hits) >= self.per_minute:
                return False
            hits.append(now)
            return True

    # Each address seen keeps an entry; without forgetting idle ones, many distinct addresses
    # (a scan, IPv6 rotation) would grow the table without bound.
    MAX_CLIENTS = 10_000

    def _forget_idle(self, now: float) -> None:
        for key in [k for k, hits in self._hits.items() if not hits or hits[-1] <= now - 60.0]:
            del self._hits[key]


def enrol_limit(request: Request) -> None:
    limiter: SlidingWindowLimiter = request.app.state.enrol_limiter
    client = request.client.host if request.client else "unknown"
    if not limiter.allow(client):
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many enrolments from this address (limit {limiter.per_minute} per minute); try again shortly",
            headers={"Retry-After": "60"},
        )
