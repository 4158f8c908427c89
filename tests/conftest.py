"""Shared fixtures: a fresh database per test on SQLite and on the real PostgreSQL server."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from typing import TYPE_CHECKING

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from server.config import Settings
from server.db import engine_for, upgrade

if TYPE_CHECKING:  # the test client (and the app behind it) only when a test asks for one: fast collection
    from fastapi.testclient import TestClient

POSTGRES_URL = os.environ.get("TIDYSIM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
# One template per pytest process: several people run the suite at once against the same server.
TEMPLATE_DB = f"tidysim_test_template_{os.getpid()}"


def _admin_engine():
    return create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")


@pytest.fixture(scope="session")
def postgres_template() -> Iterator[str]:
    """A migrated template database; each test clones it (CREATE DATABASE ... TEMPLATE is fast)."""
    admin = _admin_engine()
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


def fresh_postgres_url(template: str | None) -> str:
    name = f"tidysim_t_{uuid.uuid4().hex[:12]}"
    with _admin_engine().connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}" + (f" TEMPLATE {template}" if template else "")))
    return make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)


def drop_postgres(url: str) -> None:
    engine_for(url).dispose()
    name = make_url(url).database
    with _admin_engine().connect() as conn:
        conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))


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
    from fastapi.testclient import TestClient

    from server.main import create_app

    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def researcher_key(settings: Settings) -> str:
    from server import crud
    from server.db import session_scope

    with session_scope(settings) as session:
        return crud.create_api_key(session, "tester")


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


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


class LiveServer:
    """The app served by uvicorn on a free loopback port, in a background thread."""

    def __init__(self, settings: Settings) -> None:
        import threading

        import uvicorn

        from server.main import create_app

        from server.timeouts import uvicorn_options

        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=0, log_level="warning", **uvicorn_options(settings))
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        import time

        deadline = time.monotonic() + 60  # a thread of a busy process on a busy machine starts slowly
        while not self.server.started:  # uvicorn sets this once the socket listens
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)
        port = self.server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://127.0.0.1:{port}"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


@pytest.fixture
def live_server(settings: Settings) -> Iterator[LiveServer]:
    server = LiveServer(settings)
    yield server
    server.stop()
