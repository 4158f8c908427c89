"""Engine, sessions and schema migrations (Alembic, scripts in migrations/)."""

from __future__ import annotations

import sqlite3
import threading
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.pool import QueuePool
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from server.config import REPO_ROOT, Settings, get_settings
from server.security import private_file

MIGRATIONS_DIR = REPO_ROOT / "migrations"


class SchemaOutOfDate(RuntimeError):
    pass


SQLITE_BUSY_TIMEOUT_MS = 30000
_write_intent = threading.local()
_writer_locks: weakref.WeakKeyDictionary[Engine, threading.Lock] = weakref.WeakKeyDictionary()


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:
        # Transactions are begun by the "begin" listener below, not by the driver.
        dbapi_conn.isolation_level = None
        cursor = dbapi_conn.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:
        # Writes take the database lock up front (IMMEDIATE), so they queue instead of failing
        # when a read upgrades to a write; reads stay DEFERRED and, under WAL, never block.
        conn.exec_driver_sql("BEGIN IMMEDIATE" if getattr(_write_intent, "active", False) else "BEGIN")

    # SQLite has one writer at a time, and waiting for its file lock means sleeping in busy-handler
    # back-off steps of up to 100 ms. Writers of this process queue on this lock instead, which
    # wakes the next one at once.
    _writer_locks[engine] = threading.Lock()


@contextmanager
def writing(session: Session) -> Iterator[Session]:
    """A write transaction that commits on success and rolls back on error, all in this thread.
    Any read transaction the session had open is ended first (loaded objects stay usable)."""
    session.commit()
    lock = _writer_locks.get(session.get_bind().engine)
    if lock is None:  # PostgreSQL: row locks and MVCC do the job
        with session.begin():
            yield session
        return
    with lock:
        _write_intent.active = True
        try:
            session.connection()  # begins the transaction: BEGIN IMMEDIATE
        finally:
            _write_intent.active = False
        try:
            yield session
        except BaseException:
            session.rollback()
            raise
        session.commit()


def write_if_free(engine: Engine, work: Callable[[Connection], bool]) -> bool:
    """Run `work` in a short write transaction on a connection of its own, only if the database
    takes the write at once; else skip it. For bookkeeping a request can go without (a key's last
    use): it never waits for another writer and never raises for a busy or failing database, so a
    read-only request cannot fail or stall because of it. Returns what `work` returns (whether it
    wrote), False when skipped or failed (rolled back).

    SQLite: skipped while another thread of this process writes (`writing`'s lock, not waited
    for) or another process holds the database's write lock (busy timeout 0 for this one
    transaction, restored before the connection goes back to the pool). PostgreSQL: a lock wait
    gives up after 100 ms (`lock_timeout`); `work` should also skip locked rows."""
    if not _connection_free(engine):
        return False
    lock = _writer_locks.get(engine)
    if lock is not None and not lock.acquire(blocking=False):
        return False
    try:
        with engine.connect() as conn:
            raw = conn.connection.driver_connection if lock is not None else None
            try:
                if raw is not None:
                    raw.execute("PRAGMA busy_timeout=0")
                    _write_intent.active = True
                try:
                    transaction = conn.begin()  # SQLite: BEGIN IMMEDIATE, refused at once when locked
                finally:
                    _write_intent.active = False
                with transaction:
                    if raw is None:
                        conn.exec_driver_sql("SET LOCAL lock_timeout = '100ms'")
                    done = work(conn)
            finally:
                if raw is not None:
                    try:
                        raw.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
                    except sqlite3.Error:  # never hand a connection that does not wait back to the pool
                        conn.invalidate()
        return done
    except (SQLAlchemyError, sqlite3.Error):
        return False
    finally:
        if lock is not None:
            lock.release()


def _connection_free(engine: Engine) -> bool:
    """Whether the pool can hand out a connection without waiting for one (its timeout is
    seconds; bookkeeping goes without rather than wait). A hint: another thread may take it first."""
    pool = engine.pool
    if not isinstance(pool, QueuePool) or pool._max_overflow < 0:  # -1: no limit
        return True
    return pool.checkedout() < pool.size() + pool._max_overflow


def _private_sqlite_file(url: str) -> None:
    """A new SQLite database file is created 0600 (participants' data, key hashes), before any
    engine (ours or Alembic's) opens it; SQLite gives its -wal and -shm files the same mode."""
    database = make_url(url).database if url.startswith("sqlite") else None
    if database and database != ":memory:" and not database.startswith("file:"):
        private_file(Path(database))


def make_engine(url: str) -> Engine:
    _private_sqlite_file(url)
    if url.startswith("sqlite"):
        # One connection per request thread (anyio's default limit is 40), kept open: an overflow
        # connection is closed when handed back, and reopening one (with its PRAGMAs) on every
        # request under load cost more than the request's own queries.
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, pool_size=40, max_overflow=10)
        _configure_sqlite(engine)
        return engine
    # pool_pre_ping: after a database restart, stale connections are replaced instead of failing.
    # Up to 40 connections: one per request thread (anyio's default limit is 40), so a request
    # never waits for a connection another thread holds while itself holding a thread. 20 stay
    # open: a new PostgreSQL connection is a new server process, too slow to make per request.
    return create_engine(url, pool_pre_ping=True, pool_size=20, max_overflow=20, pool_timeout=10)


@lru_cache(maxsize=8)
def engine_for(url: str) -> Engine:
    return make_engine(url)


def session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """Sessions on the settings' database. Their `info` shares one `parsed_scenes` dict per
    factory (an app has one): crud.stored_scene's cache lives as long as the app that uses it;
    and holds the settings' scene folders, so every catalogue lookup (a study's scenes, /predict's
    target) sees the same scenes."""
    settings = settings or get_settings()
    info = {"parsed_scenes": {}, "scene_dirs": tuple(settings.scene_dirs)}
    return sessionmaker(engine_for(settings.database_url), expire_on_commit=False, info=info)


@contextmanager
def session_scope(settings: Settings | None = None) -> Iterator[Session]:
    """A session in one write transaction that commits on success and rolls back on error."""
    with session_factory(settings)() as session, writing(session):
        yield session


# --- migrations -----------------------------------------------------------------------------


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    _private_sqlite_file(url)
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    command.downgrade(alembic_config(url), revision)


def current_revision(url: str) -> str | None:
    with engine_for(url).connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str:
    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head() or ""


def ensure_schema(settings: Settings) -> None:
    """Upgrade the embedded default automatically; elsewhere refuse a schema that is behind."""
    current, head = current_revision(settings.database_url), head_revision()
    if current == head:
        return
    if settings.should_auto_upgrade:
        upgrade(settings.database_url)
        return
    raise SchemaOutOfDate(
        f"the database schema is at revision {current or 'empty'} but this code needs {head}: "
        "run `tidysim db upgrade` (with the same TIDYSIM_DATABASE_URL)"
    )
