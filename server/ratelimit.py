"""Rate limits of the public routes per client address, counted in the database: the same limit
whichever process or host answers (several `--workers`, several hosts on one PostgreSQL). Both
are paid before the body is read or validated (`PublicLimit`, the app's outermost middleware):

- enrolment: every attempt counts (`TIDYSIM_ENROL_RATE_PER_MINUTE`);
- the hand-off redeem, autosave / submit and `/predict`: malformed requests count (answered 400,
  413 or 422: no honest client sends one; the 3D app's own redeems of strangers' tickets are
  well formed). An address over `TIDYSIM_INVALID_RATE_PER_MINUTE` is refused with 429 before
  its body is read, by every process that has answered one of its malformed requests since
  (the count is the database's; each process keeps the refusal it read).

Counts are kept per address and minute (`rate_counts`); the limit applies to a sliding minute,
estimated from this minute's count and the previous minute's, weighted by how much of it is still
inside the window. The address is stored only as a hash. Refused attempts count too, so a client
that keeps hammering stays refused until it slows down."""

from __future__ import annotations

import hashlib
import re
import time

import anyio.to_thread
from fastapi import HTTPException, Request, status
from fastapi.responses import JSONResponse
from sqlalchemy import delete, select
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server import models as m
from server.db import writing

# The Table itself: declarative types `__table__` as a FromClause, which insert() does not take.
COUNTS = m.Base.metadata.tables[m.RateCount.__tablename__]


class DatabaseLimiter:
    def __init__(self, sessions: sessionmaker[Session], per_minute: int, scope: str = "enrol") -> None:
        self.sessions, self.per_minute, self.scope = sessions, per_minute, scope
        self._swept = 0  # the last minute this process deleted old counts in

    def allow(self, client: str, now: float | None = None) -> bool:
        now = time.time() if now is None else now
        minute = int(now // 60)
        key = hashlib.sha256(f"{self.scope}\0{client}".encode()).hexdigest()
        with self.sessions() as session, writing(session):
            current = self._count(session, key, minute)
            previous = session.scalar(select(COUNTS.c.count).where(COUNTS.c.key == key, COUNTS.c.minute == minute - 1)) or 0
            if minute != self._swept:  # old minutes are never read again
                session.execute(delete(COUNTS).where(COUNTS.c.minute < minute - 1))
                self._swept = minute
        inside = 1.0 - (now % 60) / 60  # the share of the previous minute still in the window
        return previous * inside + current <= self.per_minute

    @staticmethod
    def _count(session: Session, key: str, minute: int) -> int:
        """One more attempt, counted atomically (an upsert): concurrent hosts never lose one."""
        insert = postgresql_insert if session.get_bind().dialect.name == "postgresql" else sqlite_insert
        statement = insert(COUNTS).values(key=key, minute=minute, count=1)
        statement = statement.on_conflict_do_update(
            index_elements=[COUNTS.c.key, COUNTS.c.minute], set_={"count": COUNTS.c.count + 1}
        )
        return session.execute(statement.returning(COUNTS.c.count)).scalar_one()


ENROL_PATH = re.compile(r"/api/studies/[^/]+/enrol")
CHECKED_PATH = re.compile(r"/api/handoff/redeem|/api/participant/scenes/[^/]+/(?:draft|submit)|/predict")
INVALID = frozenset({400, 413, 422})  # malformed requests: no honest client sends one
PAID = "tidysim.rate_paid"  # in the scope: the enrolment attempt is counted already
REMEMBERED = 10_000  # refused addresses kept per process (the oldest forgotten first)


class PublicLimit:
    """ASGI middleware: the public routes' limits, paid before the body is read (see above)."""

    def __init__(self, app: ASGIApp, enrol: DatabaseLimiter, invalid: DatabaseLimiter) -> None:
        self.app, self.enrol, self.invalid = app, enrol, invalid
        self.refused: dict[str, float] = {}  # address -> until when, read from the database's count

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path, client = scope["path"], (scope.get("client") or ("unknown",))[0]
        if scope["method"] == "POST" and ENROL_PATH.fullmatch(path):
            if not await self._allowed(self.enrol, client):
                return await _too_many(
                    scope,
                    receive,
                    send,
                    f"too many enrolments from this address (limit {self.enrol.per_minute} per minute); try again shortly",
                )
            scope[PAID] = True
            return await self.app(scope, receive, send)
        if not CHECKED_PATH.fullmatch(path):
            return await self.app(scope, receive, send)
        until = self.refused.get(client)
        if until is not None and time.time() < until:
            return await _too_many(
                scope,
                receive,
                send,
                f"too many malformed requests from this address (limit {self.invalid.per_minute} per minute); try again shortly",
            )
        answered = 0

        async def watched(message: Message) -> None:
            nonlocal answered
            if message["type"] == "http.response.start":
                answered = message["status"]
            await send(message)

        await self.app(scope, receive, watched)
        if answered in INVALID and not await self._allowed(self.invalid, client):
            self.refused.pop(client, None)
            self.refused[client] = time.time() + 60
            while len(self.refused) > REMEMBERED:
                del self.refused[next(iter(self.refused))]

    @staticmethod
    async def _allowed(limiter: DatabaseLimiter, client: str) -> bool:
        try:
            return await anyio.to_thread.run_sync(limiter.allow, client)
        except SQLAlchemyError:  # the database is away: the route answers that (503)
            return True


async def _too_many(scope: Scope, receive: Receive, send: Send, detail: str) -> None:
    response = JSONResponse(
        {"detail": detail}, status_code=status.HTTP_429_TOO_MANY_REQUESTS, headers={"Retry-After": "60", "Connection": "close"}
    )
    await response(scope, receive, send)


def enrol_limit(request: Request) -> None:
    """The enrolment limit of a request that did not pass through PublicLimit (none of the app's)."""
    if request.scope.get(PAID):
        return
    limiter: DatabaseLimiter = request.app.state.enrol_limiter
    client = request.client.host if request.client else "unknown"
    if not limiter.allow(client):
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many enrolments from this address (limit {limiter.per_minute} per minute); try again shortly",
            headers={"Retry-After": "60"},
        )
