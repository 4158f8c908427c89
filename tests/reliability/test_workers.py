"""`tidysim serve --workers 2` as a user runs it: two API processes on one port behind the 3D app,
hand-offs issued by one process redeemed by whichever answers next, a killed worker replaced, and
everything gone after SIGTERM, and after a SIGKILL of the supervisor."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from benchmarks.bench_ui_capacity import listening_pids
from server.config import Settings
from tests.kit.harness import HTTP_TIMEOUT, ServeCommand, ticket_of, wait_until


def alive(pid: int) -> bool:
    """A process that runs (a zombie waiting for whoever adopted it to reap it has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def api_workers(parent: int) -> list[int]:
    """The parent's children that run an API worker (multiprocessing spawn children)."""
    children = Path(f"/proc/{parent}/task/{parent}/children").read_text().split()
    return [int(c) for c in children if b"spawn_main" in cmdline(int(c))]


def cmdline(pid: int) -> bytes:
    """The process's command line; empty once it has gone (a killed worker reaped between
    listing the children and reading this)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return b""


class Served(ServeCommand):
    def __init__(self, settings: Settings) -> None:
        super().__init__(settings.database_url, settings.data_dir, "--workers", "2")
        # Both listening, not only started: a worker listens once its app has started
        # (server/workers.py), and the first to answer /healthz may be the only one so far.
        try:
            wait_until(lambda: len(self.listening_workers()) == 2 and self.healthy(), 90, "two healthy API workers")
        except BaseException:
            self.stop()  # the fixture never receives it: it would keep serving after the test
            raise

    def listening_workers(self) -> list[int]:
        workers = api_workers(self.proc.pid)
        return [pid for pid in listening_pids(self.proc.pid, self.port) if pid in workers]


@pytest.fixture
def served(settings: Settings) -> Iterator[Served]:
    served = Served(settings)
    yield served
    if served.proc.poll() is None:
        served.proc.kill()
        served.proc.wait(10)


def test_two_workers_share_the_port_and_the_hand_off_tickets(served: Served) -> None:
    assert any("API processes:     2" in line for line in served.banner)
    for _ in range(6):  # new connections each time: the kernel spreads them over both workers
        token = httpx.post(f"{served.url}/api/studies/demo/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()["token"]
        link = httpx.post(
            f"{served.url}/study/demo/handoff", headers={"Authorization": f"Bearer {token}"}, timeout=HTTP_TIMEOUT
        ).json()["url"]
        ticket = ticket_of(link, "demo")
        answer = httpx.post(
            f"{served.url}/api/handoff/redeem", json={"kind": "participant", "ticket": ticket}, timeout=HTTP_TIMEOUT
        )
        assert answer.status_code == 200 and answer.json() == {"study": "demo", "token": token}


def test_a_killed_worker_is_replaced_and_sigterm_stops_everything(served: Served) -> None:
    victim, survivor = api_workers(served.proc.pid)
    os.kill(victim, signal.SIGKILL)
    wait_until(lambda: victim not in api_workers(served.proc.pid), 30, "the killed worker to be reaped")
    # the service answers meanwhile: the other worker (slowly on a busy machine, so more than one try)
    wait_until(lambda: served.healthy(timeout=HTTP_TIMEOUT), 90, "an answer while the killed worker is replaced")
    wait_until(lambda: len(api_workers(served.proc.pid)) == 2, 60, "a replacement worker")
    replacement = next(p for p in api_workers(served.proc.pid) if p != survivor)
    assert replacement != victim
    served.proc.send_signal(signal.SIGTERM)
    assert served.proc.wait(30) == 0
    assert not Path(f"/proc/{survivor}").exists() and not Path(f"/proc/{replacement}").exists()


def test_workers_exit_when_the_supervisor_is_sigkilled(served: Served) -> None:
    workers = api_workers(served.proc.pid)
    assert len(workers) == 2 and all(alive(pid) for pid in workers)
    served.proc.kill()  # no handler runs: like an OOM kill or a crash
    served.proc.wait(10)
    wait_until(lambda: not any(alive(pid) for pid in workers), 30, "the orphaned workers to exit")
    assert not served.healthy()  # nothing listens on the port any more
