"""The server as a separate process (so it can be SIGKILLed) and a private PostgreSQL cluster (so
it can be stopped without touching the shared server). Used by the reliability tests and by
benchmarks/bench_load.py."""

from __future__ import annotations

import asyncio
import glob
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any, TypeVar

import httpx

from server.config import REPO_ROOT

T = TypeVar("T")

SERVER_CODE = (
    "import sys, uvicorn; from server.main import serving_app; "
    "uvicorn.run(serving_app(), host='127.0.0.1', port=int(sys.argv[1]), log_level='warning')"
)
# As `tidysim serve --workers N` runs the API: N processes, each building its app from the environment.
WORKERS_CODE = (
    "import sys; from server.workers import serve_workers; serve_workers('127.0.0.1', int(sys.argv[1]), int(sys.argv[2]))"
)


def run_async(coroutine: Coroutine[Any, Any, T]) -> T:
    """asyncio.run in a thread of its own: the browser tests' Playwright (sync API) keeps an event
    loop running in the main thread for the whole session, where asyncio.run refuses to start."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(asyncio.run, coroutine).result()


def free_port() -> int:
    return free_ports(1)[0]


def free_ports(count: int) -> list[int]:
    """`count` different free ports: all held open while they are chosen (one closed before the
    next is chosen may be handed out again, and a server given it twice cannot start)."""
    sockets = [socket.socket() for _ in range(count)]
    try:
        for sock in sockets:
            sock.bind(("127.0.0.1", 0))
        return [sock.getsockname()[1] for sock in sockets]
    finally:
        for sock in sockets:
            sock.close()


def ticket_of(link: str, study: str) -> str:
    """The hand-off ticket inside a landing page's link to the 3D app (URL-encoded once per
    level of nesting: the app's URL, its websocket URL)."""
    while "%" in link:
        link = urllib.parse.unquote(link)
    match = re.search(rf"handoff={re.escape(study)}\.([A-Za-z0-9_-]+)", link)
    assert match, f"no hand-off ticket in {link!r}"
    return match.group(1)


# One health check's answer may take seconds on a loaded machine (a restarted server while clients
# retry, a worker starting beside one that serves): a shorter timeout than that never succeeds.
HEALTH_TIMEOUT = 10.0
HTTP_TIMEOUT = 30.0  # seconds for any other request of a test's own client: a loaded machine answers slowly


def wait_until(condition, timeout: float, what: str, interval: float = 0.05) -> None:
    """Poll `condition` until true; fail naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)


class ServerProcess:
    """`tidysim serve` as deployed: uvicorn (one process, or `workers`) on a loopback port, its own
    database. `root`: the source tree the server imports (default this one; e.g. a git worktree of
    an earlier commit, run with the same interpreter: PYTHONPATH comes before the installed package)."""

    def __init__(self, database_url: str, port: int | None = None, workers: int = 1, root: Path = REPO_ROOT, **env: str) -> None:
        self.database_url, self.port, self.workers, self.root = database_url, port or free_port(), workers, Path(root)
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "TIDYSIM_DATABASE_URL": database_url,
            "TIDYSIM_AUTO_UPGRADE": "false",
            "TIDYSIM_ENROL_RATE_PER_MINUTE": "1000000",
            "PYTHONPATH": str(self.root),
            **env,
        }
        self.proc: subprocess.Popen | None = None

    def start(self) -> ServerProcess:
        code = SERVER_CODE if self.workers == 1 else WORKERS_CODE
        self.proc = subprocess.Popen([sys.executable, "-c", code, str(self.port), str(self.workers)], env=self.env, cwd=self.root)
        wait_until(self._healthy, 60, f"the server on port {self.port}")
        return self

    @property
    def pid(self) -> int:
        """The server's process id (its supervisor's with `workers`)."""
        if self.proc is None:
            raise RuntimeError(f"the server on port {self.port} is not started (ServerProcess.start)")
        return self.proc.pid

    def _healthy(self) -> bool:
        if self.proc is not None and self.proc.poll() is not None:
            raise RuntimeError(f"the server exited with status {self.proc.returncode}")
        try:
            return httpx.get(f"{self.url}/healthz", timeout=HEALTH_TIMEOUT).status_code == 200
        except httpx.TransportError:
            return False

    def kill(self) -> None:
        """SIGKILL: no shutdown handler, no flush, no rollback - like a power cut of the process."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None:
            terminate(self.proc, 10)


def terminate(proc: subprocess.Popen, grace: float) -> None:
    """SIGTERM a running process, SIGKILL it if it has not exited within `grace` seconds."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


class ServeCommand:
    """`tidysim serve` exactly as a user runs it (its banner read, then healthy), with `env` on
    top of TIDYSIM_DATABASE_URL and TIDYSIM_DATA_DIR."""

    def __init__(self, database_url: str, data_dir: Path, *args: str, **env: str) -> None:
        self.port, ui_port = free_ports(2)
        self.url = f"http://127.0.0.1:{self.port}"
        environment = {
            **os.environ,
            "TIDYSIM_DATABASE_URL": database_url,
            "TIDYSIM_DATA_DIR": str(data_dir),
            "TIDYSIM_AUTO_UPGRADE": "true",
            "PYTHONPATH": str(REPO_ROOT),
            **env,
        }
        command = [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port), "--ui-port", str(ui_port), *args]
        self.proc = subprocess.Popen(command, env=environment, cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout is None:  # stdout=PIPE gives one: never None here
            raise RuntimeError("tidysim serve started without a pipe for its output")
        self.stdout: IO[str] = self.proc.stdout  # the banner, then what the server prints after it
        self.banner: list[str] = []
        while not any(line.startswith("  host:") for line in self.banner):
            line = self.stdout.readline()
            assert line, f"tidysim serve exited early ({self.proc.poll()}): {self.banner}"
            self.banner.append(line)
        ui = next((re.search(r"3D simulator: +http://[^:]+:(\d+)", line) for line in self.banner if "3D simulator" in line), None)
        self.ui_port = int(ui.group(1)) if ui else None  # the port really bound (a busy one is replaced)

    def healthy(self, timeout: float = HEALTH_TIMEOUT) -> bool:
        try:
            return httpx.get(f"{self.url}/healthz", timeout=timeout).status_code == 200
        except httpx.TransportError:
            return False

    def stop(self) -> None:
        terminate(self.proc, 15)


# --- a private PostgreSQL cluster ---------------------------------------------------------------


def _postgres_bin() -> Path:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
    if not found:
        raise FileNotFoundError("PostgreSQL server binaries (/usr/lib/postgresql/*/bin) are not installed")
    return Path(found[-1]).parent


class PrivateCluster:
    """initdb + pg_ctl into a temporary folder on a free port: ours to stop and start."""

    def __init__(self, folder: Path) -> None:
        self.bin, self.folder, self.port = _postgres_bin(), folder, free_port()
        self.data = folder / "data"
        # initdb and postgres refuse to run as root; then they run as the `postgres` user
        self.as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
        if self.as_user:
            shutil.chown(folder, "postgres")
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str) -> None:
        subprocess.run([*self.as_user, *args], check=True, capture_output=True, timeout=60)

    def init(self) -> PrivateCluster:
        self._run(str(self.bin / "initdb"), "-D", str(self.data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
        return self

    def start(self) -> None:
        options = f"-p {self.port} -k {self.folder} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._run(str(self.bin / "pg_ctl"), "-D", str(self.data), "-o", options, "-l", str(self.folder / "log"), "-w", "start")

    def stop(self) -> None:
        self._run(str(self.bin / "pg_ctl"), "-D", str(self.data), "-m", "fast", "-w", "stop")

    def running(self) -> bool:
        status = subprocess.run([*self.as_user, str(self.bin / "pg_ctl"), "-D", str(self.data), "status"], capture_output=True)
        return status.returncode == 0
