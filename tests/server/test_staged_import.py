"""Imports as researcher jobs (server/datasets.py import_in_batches): short transactions, nothing
half-imported ever visible, nothing of a failed or interrupted import kept."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from server import crud, datasets
from server import models as m
from server.config import Settings
from server.db import engine_for, session_factory
from sim_scenes.dataset import Dataset
from sim_scenes.simulated import simulate_dataset
from tests.server.test_participant_api import enrol, export, full_placements

TABLES = [m.Study, m.StudyScene, m.SceneDefinition, m.ParticipantRow, m.ArrangementRow, m.PlacementRow, m.AuditEvent]


def row_counts(settings: Settings) -> dict[str, int]:
    """What is stored, read on a connection of its own (committed rows only)."""
    with engine_for(settings.database_url).connect() as conn:
        return {t.__tablename__: conn.scalar(select(func.count()).select_from(t)) for t in TABLES}


def as_json(dataset: Dataset) -> dict:
    return json.loads(datasets.dump_json(dataset))


def arranged(data: dict) -> list:
    """Every participant's id, state and arrangements (the file's timestamps may be unset)."""
    return [
        (p["id"], p["state"], [{k: v for k, v in a.items() if k != "updated_at"} for a in p["arrangements"]])
        for p in data["participants"]
    ]


def study_names(client: TestClient, admin: dict) -> list[str]:
    return [s["name"] for s in client.get("/api/studies", headers=admin).json()]


def test_a_failing_import_leaves_nothing_visible_or_stored(
    settings: Settings, client: TestClient, admin: dict, study: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    dataset, _ = simulate_dataset("sim", ["dining", "office"], 12, seed=3)  # office: a scene version the import stores
    monkeypatch.setattr(datasets, "IMPORT_BATCH", 5)
    before = row_counts(settings)
    store, seen = datasets._store_participants, []

    def failing_second_batch(session, study_row, participants) -> None:
        if seen:  # the first batch is committed: stored, yet seen by no read path
            seen.append(row_counts(settings)["participants"] - before["participants"])
            seen.append((client.get("/api/studies/sim", headers=admin).status_code, study_names(client, admin)))
            raise RuntimeError("disk full")
        store(session, study_row, participants)
        seen.append("first batch")

    monkeypatch.setattr(datasets, "_store_participants", failing_second_batch)
    with session_factory(settings)() as session, pytest.raises(RuntimeError, match="disk full"):
        datasets.import_in_batches(session, dataset, None, actor="test")
    assert seen == ["first batch", 5, (404, [study])]
    assert row_counts(settings) == before


def test_a_save_succeeds_while_an_import_runs(
    settings: Settings, client: TestClient, admin: dict, study: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, me = enrol(client, study)
    dataset, _ = simulate_dataset("sim", ["dining", "office"], 12, seed=4)
    monkeypatch.setattr(datasets, "IMPORT_BATCH", 5)
    between_batches, resume = threading.Event(), threading.Event()
    writing, transactions = datasets.writing, []

    @contextmanager
    def pausing(session) -> Iterator:
        transactions.append(session)
        if len(transactions) == 4:  # stale-import check, staging and the first batch are committed
            between_batches.set()
            assert resume.wait(120)
        with writing(session):
            yield session

    monkeypatch.setattr(datasets, "writing", pausing)
    result: dict = {}

    def job() -> None:
        with session_factory(settings)() as session:
            result["out"] = datasets.import_in_batches(session, dataset, None, actor="test")

    importer = threading.Thread(target=job)
    importer.start()
    try:
        assert between_batches.wait(120)
        saved = client.put(
            "/api/participant/scenes/dining/draft", json={"seq": 1, "placements": full_placements("dining")}, headers=me
        )
        assert saved.status_code == 200 and saved.json()["applied"] is True
        assert client.get("/api/studies/sim", headers=admin).status_code == 404
    finally:
        resume.set()
        importer.join(120)
    assert result["out"].participants == 12
    assert arranged(export(client, admin, "sim")) == arranged(as_json(dataset))
    assert export(client, admin, study)["participants"][0]["arrangements"][0]["revision"] == 1


def test_an_interrupted_import_is_removed_once_stale(
    settings: Settings, client: TestClient, admin: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    dataset, _ = simulate_dataset("sim", ["dining", "office"], 8, seed=5)
    monkeypatch.setattr(datasets, "IMPORT_BATCH", 5)
    before = row_counts(settings)
    store = datasets._store_participants
    calls: list[int] = []

    def dies_in_second_batch(session, study_row, participants) -> None:
        calls.append(len(participants))
        if len(calls) == 2:
            raise KeyboardInterrupt  # the process is going: its own clean-up is not reached
        store(session, study_row, participants)

    monkeypatch.setattr(datasets, "_store_participants", dies_in_second_batch)
    monkeypatch.setattr(datasets, "_discard", lambda session, study_id: (_ for _ in ()).throw(KeyboardInterrupt))
    with session_factory(settings)() as session, pytest.raises(KeyboardInterrupt):
        datasets.import_in_batches(session, dataset, None, actor="test")
    monkeypatch.undo()
    assert row_counts(settings)["participants"] == before["participants"] + 5  # left behind, hidden
    assert "sim" not in study_names(client, admin)
    with session_factory(settings)() as session:
        assert datasets.discard_interrupted_imports(session) == 0  # still fresh: it may be running elsewhere
        again = client.post("/api/studies/sim/import", json=as_json(dataset), headers=admin)
        assert again.status_code == 409  # its participant ids are still taken
        with session.begin():  # as much time passes as an import in progress never leaves between batches
            session.execute(
                update(m.Study)
                .where(m.Study.status == crud.IMPORTING)
                .values(created_at=m.utcnow() - datasets.STALE_IMPORT - timedelta(seconds=1))
            )
        assert datasets.discard_interrupted_imports(session) == 1
    assert row_counts(settings) == before
    imported = client.post("/api/studies/sim/import", json=as_json(dataset), headers=admin)
    assert imported.status_code == 201 and imported.json()["participants"] == 8
