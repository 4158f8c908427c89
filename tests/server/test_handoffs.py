"""Hand-off tickets in the database: single use, expiry, kinds kept apart, no token at rest, and a
ticket issued by one server process redeemed through another (as with `tidysim serve --workers`)."""

from __future__ import annotations

import base64
from datetime import timedelta

from fastapi.testclient import TestClient
from sqlalchemy import select, update

from server import handoffs
from server import models as m
from server.config import Settings
from server.db import session_factory
from server.main import create_app
from tests.kit.api import bearer


def test_tickets_are_single_use_expire_and_keep_kinds_apart(settings: Settings) -> None:
    sessions = session_factory(settings)
    with sessions() as session:
        ticket = handoffs.issue(session, "participant", "study", "tsp_secret-token")
        assert handoffs.redeem(session, "rater", ticket) is None  # a participant ticket is not a rater's
        assert handoffs.redeem(session, "participant", ticket) == handoffs.Handoff("study", "tsp_secret-token")
        assert handoffs.redeem(session, "participant", ticket) is None  # used up
        assert handoffs.redeem(session, "participant", None) is None
        assert handoffs.redeem(session, "participant", "made-up") is None
        expired = handoffs.issue(session, "participant", "study", "tsp_other", ttl=timedelta(seconds=-1))
        assert handoffs.redeem(session, "participant", expired) is None


def test_the_database_holds_neither_ticket_nor_token(settings: Settings) -> None:
    token = "tsp_" + "A" * 43
    with session_factory(settings)() as session:
        ticket = handoffs.issue(session, "participant", "study", token)
        row = session.scalars(select(m.HandoffTicket)).one()
    stored = " ".join(str(v) for v in (row.ticket_hash, row.kind, row.study, row.sealed_token))
    assert token not in stored and token[4:] not in stored and ticket not in stored


def test_a_changed_row_redeems_nothing(settings: Settings) -> None:
    """The sealed token is authenticated (AES-GCM) together with the row's kind and study: a
    flipped bit, or the row moved to another study, gives no token at all."""
    with session_factory(settings)() as session:
        flipped = handoffs.issue(session, "participant", "study", "tsp_secret-token")
        row = session.scalars(select(m.HandoffTicket)).one()
        raw = bytearray(base64.urlsafe_b64decode(row.sealed_token))
        raw[-1] ^= 1
        session.execute(update(m.HandoffTicket).values(sealed_token=base64.urlsafe_b64encode(bytes(raw)).decode()))
        session.commit()
        assert handoffs.redeem(session, "participant", flipped) is None
        moved = handoffs.issue(session, "participant", "study", "tsp_secret-token")
        session.execute(update(m.HandoffTicket).values(study="another-study"))
        session.commit()
        assert handoffs.redeem(session, "participant", moved) is None
        intact = handoffs.issue(session, "participant", "study", "tsp_secret-token")
        assert handoffs.redeem(session, "participant", intact) == handoffs.Handoff("study", "tsp_secret-token")


def test_expired_tickets_are_cleared_when_new_ones_are_issued(settings: Settings) -> None:
    with session_factory(settings)() as session:
        handoffs.issue(session, "rater", "", "tsr_old", ttl=timedelta(seconds=-1))
        handoffs.issue(session, "rater", "", "tsr_new")
        assert session.scalar(select(m.HandoffTicket.id).where(m.HandoffTicket.expires_at < m.utcnow())) is None
        assert len(session.scalars(select(m.HandoffTicket)).all()) == 1


def test_a_ticket_from_one_process_is_redeemed_through_another(settings: Settings, client: TestClient, study: str) -> None:
    token = client.post(f"/api/studies/{study}/enrol", json={"consent": True}).json()["token"]
    link = client.post(f"/study/{study}/handoff", headers=bearer(token)).json()["url"]
    ticket = link.rsplit(".", 1)[1]  # ...?handoff=<study>.<ticket> inside the websocket URL
    with TestClient(create_app(settings)) as other:  # a second app: another worker's memory
        answer = other.post("/api/handoff/redeem", json={"kind": "participant", "ticket": ticket})
        assert answer.status_code == 200 and answer.json() == {"study": study, "token": token}
        again = other.post("/api/handoff/redeem", json={"kind": "participant", "ticket": ticket})
    assert again.status_code == 404 and "used or expired" in again.json()["detail"]
    assert client.post("/api/handoff/redeem", json={"kind": "participant", "ticket": ""}).status_code == 422
