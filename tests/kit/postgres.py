"""The test PostgreSQL server: a fresh database per test, cloned from a migrated template.
TIDYSIM_TEST_POSTGRES_URL names another server (default: 127.0.0.1:5432, database test)."""

from __future__ import annotations

import os
import uuid

from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from server.db import engine_for

POSTGRES_URL = os.environ.get("TIDYSIM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
# One template per pytest process: several people run the suite at once against the same server.
TEMPLATE_DB = f"tidysim_test_template_{os.getpid()}"


def admin_engine():
    return create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")


def fresh_postgres_url(template: str | None) -> str:
    name = f"tidysim_t_{uuid.uuid4().hex[:12]}"
    with admin_engine().connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}" + (f" TEMPLATE {template}" if template else "")))
    return make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)


def drop_postgres(url: str) -> None:
    engine_for(url).dispose()
    name = make_url(url).database
    with admin_engine().connect() as conn:
        conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
