"""Researcher keys managed through the REST API (server/api/keys.py) and the CLI: an admin key
lists, creates (scoped or not) and revokes them; a revoked key is refused everywhere, and a
study-scoped key cannot reach the key routes at all."""

from __future__ import annotations

import sqlite3
from datetime import datetime, timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.engine import make_url

from server import crud, db
from server import models as m
from server.cli import main
from server.config import Settings
from server.db import session_scope
from tests.kit.api import bearer


def test_an_admin_key_creates_lists_and_revokes_keys(client: TestClient, admin: dict, study: str, settings: Settings) -> None:
    made = client.post("/api/keys", json={"name": "  Ana (pilot only) ", "studies": [study, "not-yet"]}, headers=admin)
    assert made.status_code == 201, made.text
    scoped = made.json()
    assert scoped["key"].startswith("tsk_") and scoped["name"] == "Ana (pilot only)" and scoped["studies"] == ["not-yet", study]
    # Shown once: only its hash is stored, and the list never shows a key or a hash.
    with session_scope(settings) as session:
        stored = session.scalars(select(m.ApiKey.key_hash)).all()
    assert scoped["key"] not in stored
    listed = client.get("/api/keys", headers=admin).json()
    assert [(k["name"], k["studies"], k["revoked_at"], k["current"]) for k in listed] == [
        ("tester", None, None, True),
        ("Ana (pilot only)", ["not-yet", study], None, False),
    ]
    assert "tsk_" not in client.get("/api/keys", headers=admin).text and not any(
        h in client.get("/api/keys", headers=admin).text for h in stored
    )
    # The new key reaches its studies only.
    key = bearer(scoped["key"])
    assert client.get(f"/api/studies/{study}/summary", headers=key).status_code == 200
    assert [s["name"] for s in client.get("/api/studies", headers=key).json()] == [study]
    # Revoked: refused by every route, the list says when.
    revoked = client.post(f"/api/keys/{scoped['id']}/revoke", headers=admin)
    assert revoked.status_code == 200 and revoked.json()["revoked_at"] is not None
    for path in (f"/api/studies/{study}/summary", "/api/studies", f"/api/studies/{study}/export"):
        refused = client.get(path, headers=key)
        assert refused.status_code == 401 and "revoked" in refused.json()["detail"], path
    assert client.post(f"/api/keys/{scoped['id']}/revoke", headers=admin).json()["revoked_at"] == revoked.json()["revoked_at"]
    assert client.post("/api/keys/999999/revoke", headers=admin).status_code == 404
    # An admin key made here reaches every study.
    second = client.post("/api/keys", json={"name": "Ben"}, headers=admin).json()
    assert second["studies"] is None and client.get(f"/api/studies/{study}", headers=bearer(second["key"])).status_code == 200
    actions = [e["action"] for e in client.get("/api/audit", headers=admin).json()]
    assert actions[:4] == ["create_key", "revoke_key", "revoke_key", "create_key"]  # newest first; the second revoke too


def test_a_scoped_key_cannot_reach_the_key_routes(client: TestClient, admin: dict, study: str, settings: Settings) -> None:
    with session_scope(settings) as session:
        scoped = bearer(crud.create_api_key(session, "scoped", [study]))
        target = crud.new_api_key(session, "colleague")[0].id
    for method, path, body in (
        ("GET", "/api/keys", None),
        ("POST", "/api/keys", {"name": "mine"}),
        ("POST", "/api/keys", {"bad": 1}),
        ("POST", f"/api/keys/{target}/revoke", None),
        ("PATCH", f"/api/keys/{target}", {"studies": None}),
    ):
        answer = client.request(method, path, json=body, headers=scoped)
        assert answer.status_code == 403 and "admin key" in answer.json()["detail"], (method, path, answer.text)
    assert client.get("/api/keys").status_code == 401
    # Nothing was made or revoked.
    assert [(k["name"], k["revoked_at"]) for k in client.get("/api/keys", headers=admin).json()] == [
        ("tester", None),
        ("scoped", None),
        ("colleague", None),
    ]


def test_a_key_must_reach_something_and_have_a_name(client: TestClient, admin: dict) -> None:
    for body in ({"name": "x", "studies": []}, {"name": "   "}, {"name": "x", "studies": ["Not A Name"]}, {"name": "x" * 101}):
        assert client.post("/api/keys", json=body, headers=admin).status_code == 422, body
    assert len(client.get("/api/keys", headers=admin).json()) == 1


def test_revoking_ones_own_key_signs_one_out(client: TestClient, admin: dict) -> None:
    own = client.get("/api/keys", headers=admin).json()[0]
    assert own["current"]
    assert client.post(f"/api/keys/{own['id']}/revoke", headers=admin).status_code == 200
    assert client.get("/api/keys", headers=admin).status_code == 401


def test_the_cli_lists_keys(cli_env, client: TestClient, admin: dict, study: str, capsys) -> None:
    client.post("/api/keys", json={"name": "Ana", "studies": [study]}, headers=admin)
    assert main(["admin", "revoke-key", "Ana"]) == 0
    capsys.readouterr()
    assert main(["admin", "list-keys"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "last used (UTC)" in lines[0]
    assert "tester" in lines[1] and "every study (admin)" in lines[1] and lines[1].rstrip().endswith("-")
    assert "Ana" in lines[2] and study in lines[2] and not lines[2].rstrip().endswith("-")
    # The admin key was used (by the requests above); Ana's never.
    used = client.get("/api/keys", headers=admin).json()[0]["last_used_at"]
    assert f"{datetime.fromisoformat(used):%Y-%m-%d %H:%M}" in lines[1] and "never" not in lines[1]
    assert "never" in lines[2]


def test_an_admin_key_changes_the_studies_a_key_reaches(client: TestClient, admin: dict, study: str) -> None:
    other = client.post("/api/studies", json={"name": "rescope-other", "scenes": ["office"]}, headers=admin)
    assert other.status_code == 201, other.text
    made = client.post("/api/keys", json={"name": "Cleo", "studies": [study]}, headers=admin).json()
    key = bearer(made["key"])
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
    assert client.get("/api/studies/rescope-other", headers=key).status_code == 404
    # Moved to the other study: at once for the key's next request.
    moved = client.patch(f"/api/keys/{made['id']}", json={"studies": ["rescope-other"]}, headers=admin)
    assert moved.status_code == 200 and moved.json()["studies"] == ["rescope-other"], moved.text
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 404
    assert client.get("/api/studies/rescope-other", headers=key).status_code == 200
    assert client.get("/api/keys", headers=key).status_code == 403
    # Every study (an admin key): the key routes open to it.
    assert client.patch(f"/api/keys/{made['id']}", json={"studies": None}, headers=admin).json()["studies"] is None
    assert client.get("/api/keys", headers=key).status_code == 200
    # Refused, naming why: no study at all, the caller's own key, a revoked key, an unknown one.
    empty = client.patch(f"/api/keys/{made['id']}", json={"studies": []}, headers=admin)
    assert empty.status_code == 422 and "studies" in empty.text
    own = next(k for k in client.get("/api/keys", headers=admin).json() if k["current"])
    mine = client.patch(f"/api/keys/{own['id']}", json={"studies": [study]}, headers=admin)
    assert mine.status_code == 409 and "own reach" in mine.json()["detail"]
    client.post(f"/api/keys/{made['id']}/revoke", headers=admin)
    revoked = client.patch(f"/api/keys/{made['id']}", json={"studies": [study]}, headers=admin)
    assert revoked.status_code == 409 and "revoked" in revoked.json()["detail"]
    assert client.patch("/api/keys/999999", json={"studies": None}, headers=admin).status_code == 404
    assert [e["action"] for e in client.get("/api/audit", headers=admin).json()][:3] == ["revoke_key", "scope_key", "scope_key"]


# --- when a key was last used ----------------------------------------------------------------


def stored_last_use(settings: Settings, key_id: int) -> datetime | None:
    """The key's last use as stored, read without taking a write lock."""
    with db.session_factory(settings)() as session:
        return session.scalar(select(m.ApiKey.last_used_at).where(m.ApiKey.id == key_id))


def listed_last_use(client: TestClient, admin: dict, key_id: int) -> str | None:
    return next(k["last_used_at"] for k in client.get("/api/keys", headers=admin).json() if k["id"] == key_id)


def test_a_keys_use_is_written_at_most_once_a_minute(
    client: TestClient, admin: dict, study: str, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    made = client.post("/api/keys", json={"name": "Ana", "studies": [study]}, headers=admin).json()
    assert made["last_used_at"] is None and listed_last_use(client, admin, made["id"]) is None
    key = bearer(made["key"])
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
    first = stored_last_use(settings, made["id"])
    assert first is not None and first.tzinfo is not None
    assert datetime.fromisoformat(listed_last_use(client, admin, made["id"])) == first
    # Within the minute, further requests write nothing (the stored time stays as it was).
    for path in (f"/api/studies/{study}", f"/api/studies/{study}/summary", "/api/studies"):
        assert client.get(path, headers=key).status_code == 200
    assert stored_last_use(settings, made["id"]) == first
    # A minute later, the next request writes the time of its use.
    later = first + crud.KEY_USE_INTERVAL + timedelta(seconds=1)
    monkeypatch.setattr(crud, "key_use_clock", lambda: later)
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
    assert stored_last_use(settings, made["id"]) == later
    # A refused key records nothing; the listing shows the admin key's own use too.
    revoked = client.post(f"/api/keys/{made['id']}/revoke", headers=admin).json()
    monkeypatch.setattr(crud, "key_use_clock", lambda: later + 2 * crud.KEY_USE_INTERVAL)
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 401
    assert stored_last_use(settings, made["id"]) == later and datetime.fromisoformat(revoked["last_used_at"]) == later
    assert client.get("/api/keys", headers=admin).json()[0]["last_used_at"] is not None


def test_a_busy_or_failing_database_never_fails_a_request_for_the_keys_use(
    client: TestClient, admin: dict, study: str, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The use is recorded only when the database takes the write at once: a writer of this
    process, another process's write lock (SQLite) or a lock on the key's row (PostgreSQL) make
    the request go on without it, as does a write that fails; a later request records it."""
    with session_scope(settings) as session:
        row, secret = crud.new_api_key(session, "busy", [study])
    key, key_id = bearer(secret), row.id
    engine = db.engine_for(settings.database_url)
    if engine.dialect.name == "sqlite":
        # Another thread of this process writing: the request does not wait for its lock.
        lock = db._writer_locks[engine]
        with lock:
            assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
        assert stored_last_use(settings, key_id) is None
        # Another process holding the database's write lock: not waited for either.
        other = sqlite3.connect(make_url(settings.database_url).database, isolation_level=None, timeout=0)
        try:
            other.execute("BEGIN IMMEDIATE")
            assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
            assert stored_last_use(settings, key_id) is None
        finally:
            other.execute("ROLLBACK")
            other.close()
    else:
        # The key's row locked by another transaction: skipped, not waited for.
        with engine.connect() as other, other.begin():
            other.execute(text("SELECT id FROM api_keys WHERE id = :id FOR UPDATE"), {"id": key_id})
            assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
        assert stored_last_use(settings, key_id) is None
    # A write that fails (here a statement the database refuses) leaves the request as it was.
    with monkeypatch.context() as patched:
        patched.setattr(crud, "_NOTE_KEY_USE", text("UPDATE no_such_table SET last_used_at = :now"))
        assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
    assert stored_last_use(settings, key_id) is None
    # Once the database is free, the next request records the use; the pool's connections wait
    # for locks again as before (a write of the API still succeeds).
    assert client.get(f"/api/studies/{study}", headers=key).status_code == 200
    assert stored_last_use(settings, key_id) is not None
    assert client.patch(f"/api/studies/{study}", json={"title": "Busy"}, headers=key).json()["title"] == "Busy"
    if engine.dialect.name == "sqlite":
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == db.SQLITE_BUSY_TIMEOUT_MS
