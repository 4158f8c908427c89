"""Enrolment rate limit per client address, counted in the database: the same limit whichever
process or host answers (several `--workers`, several hosts on one PostgreSQL).

Counts are kept per address and minute (`rate_counts`); the limit applies to a sliding minute,
estimated from this minute's count and the previous minute's, weighted by how much of it is still
inside the window. The address is stored only as a hash. Refused attempts count too, so a client
that keeps hammering stays refused until it slows down."""

from __future__ import annotations

import hashlib
import time

from fastapi import HTTPException, Request, status
from sqlalchemy import delete, select
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from server import models as m
from server.db import writing

COUNTS = m.RateCount.__table__


class DatabaseLimiter:
    def __init__(self, sessions, per_minute: int, scope: str = "enrol") -> None:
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
        statement = statement.on_conflict_do_update(index_elements=[COUNTS.c.key, COUNTS.c.minute],
                                                    set_={"count": COUNTS.c.count + 1})  # fmt: skip
        return session.execute(statement.returning(COUNTS.c.count)).scalar_one()


def enrol_limit(request: Request) -> None:
    limiter: DatabaseLimiter = request.app.state.enrol_limiter
    client = request.client.host if request.client else "unknown"
    if not limiter.allow(client):
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many enrolments from this address (limit {limiter.per_minute} per minute); try again shortly",
            headers={"Retry-After": "60"},
        )
