"""The hosts serving one database. Each `tidysim serve` registers under its `host_id`
(TIDYSIM_HOST_ID, default the machine's name) and keeps a heartbeat, so `tidysim hosts` shows
which hosts are live. SQLite is single-host by design (its file lock does not hold across
machines, e.g. on a network share): a second host on the same SQLite file is refused."""

from __future__ import annotations

import logging
import threading
from datetime import timedelta

from sqlalchemy import select, update

from server import models as m
from server.config import Settings
from server.db import session_scope

log = logging.getLogger("tidysim")

HEARTBEAT_SECONDS = 30.0
LIVE_SECONDS = 3 * HEARTBEAT_SECONDS  # a host silent this long is gone (crashed or stopped)


class SingleHostOnly(RuntimeError):
    """Another host is serving this SQLite database."""


def register(settings: Settings) -> None:
    """Record this host as serving the database; on SQLite, refuse while another host is live."""
    with session_scope(settings) as session:
        now = m.utcnow()
        if settings.is_sqlite:
            other = session.scalar(
                select(m.ServerHost).where(
                    m.ServerHost.host_id != settings.host_id, m.ServerHost.last_seen > now - timedelta(seconds=LIVE_SECONDS)
                )
            )
            if other is not None:
                raise SingleHostOnly(
                    f"host {other.host_id!r} is serving this SQLite database (heartbeat "
                    f"{(now - other.last_seen).total_seconds():.0f} s ago), and this host is {settings.host_id!r}: "
                    "SQLite serves one host only. For several hosts use PostgreSQL "
                    "(TIDYSIM_DATABASE_URL=postgresql+psycopg://...); if this is the same machine under a new "
                    f"name, set TIDYSIM_HOST_ID={other.host_id}"
                )
        row = session.get(m.ServerHost, settings.host_id)
        if row is None:
            session.add(m.ServerHost(host_id=settings.host_id, api_url=settings.api_base_url, started_at=now, last_seen=now))
        else:
            row.api_url, row.started_at, row.last_seen = settings.api_base_url, now, now


def live_hosts(settings: Settings) -> list[m.ServerHost]:
    with session_scope(settings) as session:
        since = m.utcnow() - timedelta(seconds=LIVE_SECONDS)
        return list(session.scalars(select(m.ServerHost).where(m.ServerHost.last_seen > since).order_by(m.ServerHost.host_id)))


def beat(settings: Settings) -> None:
    with session_scope(settings) as session:
        session.execute(update(m.ServerHost).where(m.ServerHost.host_id == settings.host_id).values(last_seen=m.utcnow()))


def start_heartbeat(settings: Settings, stop: threading.Event) -> threading.Thread:
    def run() -> None:
        while not stop.wait(HEARTBEAT_SECONDS):
            try:
                beat(settings)
            except Exception as exc:  # a database outage must not end the server
                log.warning("host heartbeat failed: %s", exc)

    thread = threading.Thread(target=run, name="host-heartbeat", daemon=True)
    thread.start()
    return thread


def public_base_url(settings: Settings) -> str:
    """Where people reach the REST app, for links printed away from a request (e.g. `tidysim
    ratings create`): TIDYSIM_PUBLIC_URL, else the address a live `tidysim serve` registered (the
    port it really serves on), else the configured host and port."""
    if settings.public_url:
        return settings.public_url.rstrip("/")
    newest = max(live_hosts(settings), key=lambda host: host.started_at, default=None)
    return (newest.api_url if newest is not None else settings.api_base_url).rstrip("/")
