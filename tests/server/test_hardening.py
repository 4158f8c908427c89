"""Participants cannot mark themselves simulated; study-scoped researcher keys;
strict types on ratings and seq; the database file and model folders are private."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server import crud
from server.cli import main
from server.config import Settings
from server.db import engine_for, ensure_schema, session_scope, upgrade
from server.security import private_dir
from tests.kit.api import bearer
from tests.server.test_auth import make_rater


def test_only_a_researcher_key_of_the_study_enrols_simulated_participants(
    client: TestClient, admin: dict, settings, study: str
) -> None:
    body = {"consent": True, "simulated": True}
    refused = client.post(f"/api/studies/{study}/enrol", json=body)
    assert refused.status_code == 403 and "researcher key" in refused.json()["detail"]
    with session_scope(settings) as session:
        elsewhere = crud.create_api_key(session, "other", ["other-study"])
    assert client.post(f"/api/studies/{study}/enrol", json=body, headers=bearer(elsewhere)).status_code == 403
    assert client.post(f"/api/studies/{study}/enrol", json={**body, "simulated": "true"}).status_code == 422
    assert client.post(f"/api/studies/{study}/enrol", json=body, headers=admin).status_code == 201
    rows = client.get(f"/api/studies/{study}/participants", headers=admin).json()
    assert [p["simulated"] for p in rows] == [True]  # the refused ones stored nothing


def test_a_scoped_key_sees_and_changes_only_its_studies(cli_env, client: TestClient, admin: dict, study: str, capsys) -> None:
    other = {"name": "other", "title": "Other", "scenes": ["office"]}
    assert client.post("/api/studies", json=other, headers=admin).status_code == 201
    assert main(["admin", "create-key", "pilot-team", "--study", study]) == 0
    out = capsys.readouterr()
    scoped = bearer(out.out.strip())
    assert f"reaches only the studies {study}" in out.err

    assert [s["name"] for s in client.get("/api/studies", headers=scoped).json()] == [study]
    assert client.get(f"/api/studies/{study}/export", headers=scoped).status_code == 200
    assert client.patch(f"/api/studies/{study}", json={"title": "Renamed"}, headers=scoped).status_code == 200
    for method, path in [
        ("GET", "/api/studies/other"),
        ("GET", "/api/studies/other/export"),
        ("GET", "/api/studies/other/participants"),
        ("GET", "/api/studies/other/models"),
    ]:
        r = client.request(method, path, headers=scoped)
        assert r.status_code == 404 and r.json()["detail"] == "no study named 'other'", (path, r.text)
    assert client.patch("/api/studies/other", json={"title": "x"}, headers=scoped).status_code == 404
    created = client.post("/api/studies", json={**other, "name": "third"}, headers=scoped)
    assert created.status_code == 403 and study in created.json()["detail"]
    assert client.get("/api/audit", headers=scoped).status_code == 403
    assert client.get("/api/studies/other", headers=admin).json()["title"] == "Other"  # unchanged
    assert len(client.get("/api/studies", headers=admin).json()) == 2  # admin keys as before


def test_rating_and_seq_take_no_coerced_values(client: TestClient, settings, study: str) -> None:
    _, item_id, token = make_rater(settings)
    rater = bearer(token)
    for body in ({"seq": 1, "rating": True}, {"seq": 1, "rating": "7"}, {"seq": "1", "rating": 7}, {"seq": True, "rating": 7}):
        assert client.put(f"/api/rater/items/{item_id}", json=body, headers=rater).status_code == 422, body
    assert client.put(f"/api/rater/items/{item_id}", json={"seq": 1, "rating": 7}, headers=rater).json()["rating"] == 7.0


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_the_sqlite_database_and_model_folders_are_private(tmp_path: Path) -> None:
    database = tmp_path / "new.db"
    url = f"sqlite:///{database}"

    upgrade(url)
    with engine_for(url).connect() as conn:  # WAL files appear with the first connection
        conn.exec_driver_sql("CREATE TABLE t (x)")
        conn.exec_driver_sql("INSERT INTO t VALUES (1)")
        conn.commit()
        files = [p for p in tmp_path.iterdir() if p.name.startswith("new.db")]
        assert {p.name for p in files} >= {"new.db", "new.db-wal"}
        assert {p.name: _mode(p) for p in files} == {p.name: 0o600 for p in files}
    engine_for(url).dispose()
    before = _mode(tmp_path)
    folder = private_dir(tmp_path / "data" / "models" / "pilot" / "v1-NeatNet", exist_ok=False)
    assert [_mode(p) for p in (folder, *list(folder.parents)[:3])] == [0o700] * 4
    assert _mode(tmp_path) == before  # an existing parent keeps its mode
    with pytest.raises(FileExistsError):
        private_dir(folder, exist_ok=False)


def test_a_new_settings_database_is_private(tmp_path: Path) -> None:
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'auto.db'}")
    ensure_schema(settings)
    assert _mode(tmp_path / "auto.db") == 0o600
