"""Shared fixtures: a fresh database per test on SQLite and on the real PostgreSQL server."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.engine import make_url

from server import crud
from server.config import Settings
from server.db import engine_for, session_scope, upgrade
from server.main import create_app
from tests.kit.api import LiveServer, bearer
from tests.kit.postgres import POSTGRES_URL, TEMPLATE_DB, admin_engine, drop_postgres, fresh_postgres_url


@pytest.fixture(scope="session")
def postgres_template() -> Iterator[str]:
    """A migrated template database; each test clones it (CREATE DATABASE ... TEMPLATE is fast)."""
    admin = admin_engine()
    try:
        with admin.connect() as conn:
            conn.execute(text(f"DROP DATABASE IF EXISTS {TEMPLATE_DB} WITH (FORCE)"))
            conn.execute(text(f"CREATE DATABASE {TEMPLATE_DB}"))
    except Exception as exc:
        pytest.fail(f"PostgreSQL at {POSTGRES_URL} is required for these tests: {exc}")
    url = make_url(POSTGRES_URL).set(database=TEMPLATE_DB).render_as_string(hide_password=False)
    upgrade(url)
    engine_for(url).dispose()
    yield TEMPLATE_DB
    with admin.connect() as conn:
        conn.execute(text(f"DROP DATABASE IF EXISTS {TEMPLATE_DB} WITH (FORCE)"))
    admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path) -> Iterator[str]:
    """A migrated, empty database on each backend."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'tidysim.db'}"
        upgrade(url)
        yield url
        engine_for(url).dispose()
    else:
        url = fresh_postgres_url(request.getfixturevalue("postgres_template"))
        yield url
        drop_postgres(url)


@pytest.fixture
def settings(db_url: str, tmp_path) -> Settings:
    return Settings(database_url=db_url, data_dir=tmp_path / "data", enrol_rate_per_minute=100_000, auto_upgrade=False)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def researcher_key(settings: Settings) -> str:
    with session_scope(settings) as session:
        return crud.create_api_key(session, "tester")


@pytest.fixture
def admin(researcher_key: str) -> dict[str, str]:
    """Headers of a researcher."""
    return bearer(researcher_key)


@pytest.fixture
def study(client: TestClient, admin: dict[str, str]) -> str:
    """A two-scene study (an abstract and a real scene)."""
    body = {"name": "pilot", "title": "Pilot", "scenes": ["abstract_1", "dining"], "completion_code": "C0DE42"}
    response = client.post("/api/studies", json=body, headers=admin)
    assert response.status_code == 201, response.text
    return "pilot"


@pytest.fixture
def live_server(settings: Settings) -> Iterator[LiveServer]:
    server = LiveServer(settings)
    yield server
    server.stop()
