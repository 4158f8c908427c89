"""One-time hand-off tickets: how a participant token (or a rater token) travels from a landing
page, served by the REST app, to the viser app without ever appearing in a URL.

The landing page, after enrolment, exchanges its token for a short-lived random ticket and opens
the viser page with the ticket inside the websocket URL; the viser app redeems the ticket once
(POST /handoff/redeem) and keeps the token in the viser origin's localStorage (for reloads).
Tickets live in the database, so the process that issues one and the one that redeems it may
differ (`tidysim serve --workers N`). A row holds the ticket's hash and the token sealed with a
key derived from the ticket itself: the database alone reveals no token.
"""

from __future__ import annotations

import base64
import hashlib
import secrets
from dataclasses import dataclass
from datetime import timedelta
from typing import Literal

from sqlalchemy import delete
from sqlalchemy.orm import Session

from server import models as m
from server.db import writing
from server.security import hash_secret

Kind = Literal["participant", "rater"]  # a rater ticket can never open a participant session
TICKET_TTL = timedelta(minutes=10)


@dataclass(frozen=True)
class Handoff:
    study: str
    token: str


def _keystream(ticket: str, length: int) -> bytes:
    # A one-time key: each ticket is 192 random bits, used for one token, then deleted.
    return hashlib.shake_256(b"tidysim-handoff\x00" + ticket.encode()).digest(length)


def _seal(ticket: str, token: str) -> str:
    data = token.encode()
    return base64.urlsafe_b64encode(bytes(a ^ b for a, b in zip(data, _keystream(ticket, len(data))))).decode()


def _unseal(ticket: str, sealed: str) -> str:
    data = base64.urlsafe_b64decode(sealed)
    return bytes(a ^ b for a, b in zip(data, _keystream(ticket, len(data)))).decode()


def issue(session: Session, kind: Kind, study: str, token: str, ttl: timedelta = TICKET_TTL) -> str:
    """A new ticket for `token` (committed); expired tickets are cleared on the way."""
    ticket = secrets.token_urlsafe(24)
    now = m.utcnow()
    with writing(session):
        session.execute(delete(m.HandoffTicket).where(m.HandoffTicket.expires_at < now))
        session.add(m.HandoffTicket(ticket_hash=hash_secret(ticket), kind=kind, study=study,
                                    sealed_token=_seal(ticket, token), expires_at=now + ttl))  # fmt: skip
    return ticket


def redeem(session: Session, kind: Kind, ticket: str | None) -> Handoff | None:
    """The hand-off of a valid ticket of this kind, which is used up; else None. Deleting the row
    is what claims it, so two redemptions of one ticket never both succeed."""
    if not ticket:
        return None
    with writing(session):
        row = session.execute(
            delete(m.HandoffTicket)
            .where(m.HandoffTicket.ticket_hash == hash_secret(ticket), m.HandoffTicket.kind == kind)
            .returning(m.HandoffTicket.study, m.HandoffTicket.sealed_token, m.HandoffTicket.expires_at)
        ).first()
    if row is None or row.expires_at < m.utcnow():
        return None
    return Handoff(row.study, _unseal(ticket, row.sealed_token))
