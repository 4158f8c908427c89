"""One-time hand-off tickets: how a participant token (or a rater token) travels from a landing
page, served by the REST app, to the viser app without ever appearing in a URL.

The landing page, after enrolment, exchanges its token for a short-lived random ticket and opens
the viser page with the ticket inside the websocket URL; the viser app redeems the ticket once
(POST /handoff/redeem) and keeps the token in the viser origin's localStorage (for reloads).
Tickets live in the database, so the process that issues one and the one that redeems it may
differ (`tidysim serve --workers N`). A row holds the ticket's hash and the token sealed with
AES-256-GCM under a key derived from the ticket itself (HKDF-SHA256): the database alone reveals
no token, and a changed row fails authentication instead of yielding another token.
"""

from __future__ import annotations

import base64
import secrets
from datetime import timedelta
from typing import Literal

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers.aead import AESGCM
from cryptography.hazmat.primitives.kdf.hkdf import HKDF
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from server import models as m
from server.db import writing
from server.links import Handoff
from server.security import hash_secret

# A ticket redeems only as its kind: a rater ticket never opens a participant session, and a
# resume link (a researcher hands it to a participant on a new device) is not a 3D-app ticket.
# A preview ticket (the dashboard's read-only 3D view) carries no credential, only which
# arrangement to show: "<participant id> <scene id>". A test-run ticket (the dashboard's "Try the
# study") lets one consent enrol a researcher's test run, even in a study not open to
# participants; it carries the participant id the run gets.
Kind = Literal["participant", "rater", "resume", "preview", "test_run"]
TICKET_TTL = timedelta(minutes=10)
NONCE_BYTES = 12  # AES-GCM's standard nonce, random per sealed token
RESUME_TTL = timedelta(days=7)


def _cipher(ticket: str) -> AESGCM:
    # Each ticket is 192 random bits, used for one token, then deleted: HKDF needs no salt.
    key = HKDF(algorithm=hashes.SHA256(), length=32, salt=None, info=b"tidysim-handoff").derive(ticket.encode())
    return AESGCM(key)


def _seal(ticket: str, token: str, kind: str, study: str) -> str:
    """nonce + AES-GCM(token), with the row's kind and study authenticated alongside."""
    nonce = secrets.token_bytes(NONCE_BYTES)
    return base64.urlsafe_b64encode(nonce + _cipher(ticket).encrypt(nonce, token.encode(), f"{kind}\0{study}".encode())).decode()


def _unseal(ticket: str, sealed: str, kind: str, study: str) -> str | None:
    """The token, or None when the sealed value, its kind or its study was changed."""
    data = base64.urlsafe_b64decode(sealed)
    try:
        return _cipher(ticket).decrypt(data[:NONCE_BYTES], data[NONCE_BYTES:], f"{kind}\0{study}".encode()).decode()
    except InvalidTag:
        return None


def issue(session: Session, kind: Kind, study: str, token: str, ttl: timedelta = TICKET_TTL) -> str:
    """A new ticket for `token` (committed)."""
    with writing(session):
        return add(session, kind, study, token, ttl)


def add(session: Session, kind: Kind, study: str, token: str, ttl: timedelta) -> str:
    """A new ticket for `token` in the caller's write transaction; expired tickets are cleared."""
    ticket = secrets.token_urlsafe(24)
    now = m.utcnow()
    session.execute(delete(m.HandoffTicket).where(m.HandoffTicket.expires_at < now))
    session.add(
        m.HandoffTicket(
            ticket_hash=hash_secret(ticket),
            kind=kind,
            study=study,
            sealed_token=_seal(ticket, token, kind, study),
            expires_at=now + ttl,
        )
    )
    return ticket


def redeem(session: Session, kind: Kind, ticket: str | None) -> Handoff | None:
    """The hand-off of a valid ticket of this kind, which is used up; else None. Deleting the row
    is what claims it, so two redemptions of one ticket never both succeed."""
    with writing(session):
        return claim(session, kind, ticket)


def claim(session: Session, kind: Kind, ticket: str | None) -> Handoff | None:
    """`redeem` in the caller's write transaction: a rollback leaves the ticket unused."""
    if not ticket:
        return None
    row = session.execute(
        delete(m.HandoffTicket)
        .where(m.HandoffTicket.ticket_hash == hash_secret(ticket), m.HandoffTicket.kind == kind)
        .returning(m.HandoffTicket.study, m.HandoffTicket.sealed_token, m.HandoffTicket.expires_at)
    ).first()
    if row is None or row.expires_at < m.utcnow():
        return None
    token = _unseal(ticket, row.sealed_token, kind, row.study)
    return Handoff(row.study, token) if token is not None else None


def is_live(session: Session, kind: Kind, study: str, ticket: str | None) -> bool:
    """Whether `ticket` is an unused, unexpired ticket of this kind for `study` (not used up)."""
    if not ticket:
        return False
    row = session.execute(
        select(m.HandoffTicket.sealed_token, m.HandoffTicket.expires_at).where(
            m.HandoffTicket.ticket_hash == hash_secret(ticket), m.HandoffTicket.kind == kind, m.HandoffTicket.study == study
        )
    ).first()
    return row is not None and row.expires_at >= m.utcnow() and _unseal(ticket, row.sealed_token, kind, study) is not None
