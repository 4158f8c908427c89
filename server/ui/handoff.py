"""One-time hand-off tickets: how a participant token travels from the study landing page
(served by the REST app) to the viser app without ever appearing in a URL.

The landing page, after enrolment, exchanges its token for a short-lived random ticket and opens
the viser page with the ticket inside the websocket URL; the viser app redeems the ticket once and
then keeps the token in the viser origin's localStorage (for reloads). The store lives in memory
of the one `tidysim serve` process that runs both the REST app and the viser app.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass

TICKET_TTL_SECONDS = 600.0


@dataclass(frozen=True)
class Handoff:
    study: str
    token: str


class HandoffStore:
    def __init__(self, ttl_seconds: float = TICKET_TTL_SECONDS) -> None:
        self._ttl = ttl_seconds
        self._lock = threading.Lock()
        self._tickets: dict[str, tuple[float, Handoff]] = {}

    def issue(self, study: str, token: str) -> str:
        ticket = secrets.token_urlsafe(24)
        now = time.monotonic()
        with self._lock:
            self._drop_expired(now)
            self._tickets[ticket] = (now + self._ttl, Handoff(study, token))
        return ticket

    def redeem(self, ticket: str | None) -> Handoff | None:
        """The hand-off for a valid ticket (which is then used up), else None."""
        if not ticket:
            return None
        with self._lock:
            self._drop_expired(time.monotonic())
            entry = self._tickets.pop(ticket, None)
        return entry[1] if entry else None

    def _drop_expired(self, now: float) -> None:
        for ticket in [t for t, (expires, _) in self._tickets.items() if expires < now]:
            del self._tickets[ticket]


# Shared by server.ui.pages (issues tickets) and server.ui.app (redeems them).
HANDOFFS = HandoffStore()
