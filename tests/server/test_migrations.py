"""Upgrade from empty, downgrade to empty, upgrade again, on both databases."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

from server import db
from server.config import Settings
from server.models import Base
from tests.kit.postgres import drop_postgres, fresh_postgres_url


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def empty_url(request: pytest.FixtureRequest, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'm.db'}"
    else:
        url = fresh_postgres_url(None)
        yield url
        drop_postgres(url)


def tables(url: str) -> set[str]:
    db.engine_for(url).dispose()
    return set(inspect(db.engine_for(url)).get_table_names()) - {"alembic_version"}


def test_upgrade_downgrade_upgrade(empty_url: str) -> None:
    db.upgrade(empty_url)
    assert tables(empty_url) == set(Base.metadata.tables)
    assert db.current_revision(empty_url) == db.head_revision()
    db.downgrade(empty_url)
    assert tables(empty_url) == set() and db.current_revision(empty_url) is None
    db.upgrade(empty_url)
    assert tables(empty_url) == set(Base.metadata.tables)


def test_schema_behind_names_the_upgrade_command(empty_url: str) -> None:
    with pytest.raises(db.SchemaOutOfDate, match="tidysim db upgrade"):
        db.ensure_schema(Settings(database_url=empty_url, auto_upgrade=False))


def test_embedded_default_upgrades_itself(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'auto.db'}"
    db.ensure_schema(Settings(database_url=url))
    assert db.current_revision(url) == db.head_revision()


def test_models_match_migrations(empty_url: str) -> None:
    """autogenerate finds nothing to change after upgrading: the ORM and migrations agree."""

    db.upgrade(empty_url)
    with db.engine_for(empty_url).connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []


def test_0008_gives_every_study_its_consent_text_as_version_1(empty_url: str) -> None:
    db.upgrade(empty_url, "0007")
    with db.engine_for(empty_url).begin() as conn:
        conn.execute(
            text(
                "INSERT INTO studies (name, title, consent_text, instructions, status, ask_for_computer, created_at) "
                "VALUES ('old', '', 'We keep your arrangements.', '', 'open', false, '2026-01-02 10:00:00+00:00')"
            )
        )
        study_id = conn.execute(text("SELECT id FROM studies")).scalar_one()
        conn.execute(
            text(
                "INSERT INTO participants (public_id, study_id, state, simulated, started_at) "
                "VALUES ('p_000000000001', :s, 'started', false, '2026-01-02 10:05:00+00:00')"
            ),
            {"s": study_id},
        )
    db.upgrade(empty_url)
    with db.engine_for(empty_url).connect() as conn:
        assert conn.execute(text("SELECT version, text FROM consent_versions")).all() == [(1, "We keep your arrangements.")]
        # Which text an earlier participant saw was not recorded; they are no test run.
        assert conn.execute(text("SELECT consent_version, test_run FROM participants")).one() == (None, False)
    db.downgrade(empty_url, "0007")
    assert "consent_versions" not in tables(empty_url)


def test_0009_adds_a_keys_last_use_and_takes_it_away(empty_url: str) -> None:
    db.upgrade(empty_url, "0008")
    with db.engine_for(empty_url).begin() as conn:
        conn.execute(
            text("INSERT INTO api_keys (name, key_hash, created_at) VALUES ('old', :h, '2026-01-02 10:00:00+00:00')"),
            {"h": "a" * 64},
        )
    db.upgrade(empty_url)
    with db.engine_for(empty_url).connect() as conn:
        assert conn.execute(text("SELECT name, last_used_at FROM api_keys")).one() == ("old", None)  # never used so far
    db.downgrade(empty_url, "0008")
    db.engine_for(empty_url).dispose()
    assert "last_used_at" not in {c["name"] for c in inspect(db.engine_for(empty_url)).get_columns("api_keys")}
    with db.engine_for(empty_url).connect() as conn:
        assert conn.execute(text("SELECT name FROM api_keys")).scalars().all() == ["old"]
