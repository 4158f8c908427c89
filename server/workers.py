"""`tidysim serve --workers N [--ui-workers M]`: N REST API processes on one port (and M 3D-app
processes on the UI port).

Each worker opens a listening socket of its own on the same address (SO_REUSEPORT), and the kernel
spreads new connections over them. uvicorn's own `workers=N` shares one socket instead, and the
worker that wakes first accepts every pending connection: measured here, 20 keep-alive clients
often all landed on one of two workers, which then did all the work (docs/benchmarks.md).
All state is in the database, so any worker may answer any request; the parent process keeps the
workers running (a worker that dies is started again) and stops them on SIGINT / SIGTERM; workers
end by themselves when the parent dies in any other way (`die_with_parent`).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import socket
import sys
import threading
import time

from server.config import get_settings

log = logging.getLogger("tidysim")

# A worker that exits with an error this soon is broken (e.g. the schema is out of date) and would
# fail the same way again: stop. One killed by a signal, or failing later, is started again.
STARTUP_GRACE_SECONDS = 20.0
_spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no threads or sockets inherited


def reuse_port_socket(host: str, port: int, listen: bool = True) -> socket.socket:
    """A socket bound to (host, port) beside others (SO_REUSEPORT). With listen=False it joins the
    kernel's share of new connections only when its owner calls listen()."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((host, port))
    if listen:
        sock.listen(2048)
    return sock


def free_port(host: str) -> int:
    """A port no one listens on now (for the 3D-app workers, which must all bind the same one)."""
    with reuse_port_socket(host, 0) as sock:
        return sock.getsockname()[1]


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int) -> None:
    """End this process when `parent` goes, however it goes (SIGKILL and OOM kills included): a
    worker left behind would keep serving the old code, sharing its port (SO_REUSEPORT) with the
    next server. Linux sends SIGTERM on the parent's death (uvicorn then shuts down cleanly);
    elsewhere a thread watches for being adopted by another process."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    else:

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(1.0)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)


def serve_one(host: str, port: int, parent: int) -> None:
    """One worker: the app from the environment's settings (TIDYSIM_*), on its own socket."""
    die_with_parent(parent)
    import uvicorn  # noqa: PLC0415 keeps uvicorn out of `tidysim --help`

    # A bounded graceful shutdown: in-flight requests finish, a stuck client cannot keep the
    # worker (and its port) alive after its supervisor is gone.
    from server.timeouts import uvicorn_options  # noqa: PLC0415 keeps uvicorn out of `tidysim --help`

    config = uvicorn.Config(
        "server.main:serving_app",
        factory=True,
        host=host,
        port=port,
        log_level="warning",
        timeout_graceful_shutdown=10,
        **uvicorn_options(get_settings()),
    )
    # Bound, not listening: uvicorn listens after loading the app and its start-up, so a starting
    # (or replacement) worker takes no connections it would leave waiting meanwhile.
    uvicorn.Server(config).run(sockets=[reuse_port_socket(host, port, listen=False)])


def serve_ui_one(host: str, port: int, parent: int) -> None:
    """One 3D-app worker (`--ui-workers`): a viser server listening on the shared UI port, until
    SIGINT / SIGTERM. It reaches the data only through the REST API, like every tab."""
    die_with_parent(parent)
    from server.ui import start_ui, viser_compat  # noqa: PLC0415 keeps viser out of `tidysim --help`

    viser_compat.share_port()
    settings = get_settings().model_copy(update={"host": host, "ui_port": port})
    ui = start_ui(settings, settings.api_base_url)
    if ui.get_port() != port:  # viser moves off a port it cannot bind: another program holds it
        ui.stop()
        raise SystemExit(f"tidysim: error: the 3D app port {port} is in use by another program")
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    stop.wait()
    ui.stop()


class WorkerFailed(RuntimeError):
    pass


def serve_workers(
    host: str, port: int, count: int, stop: threading.Event | None = None, ui_port: int = 0, ui_count: int = 0
) -> None:
    """Run `count` API workers (and `ui_count` 3D-app workers on `ui_port`) until SIGINT /
    SIGTERM (or `stop` is set)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
    started: dict[multiprocessing.process.BaseProcess, float] = {}  # worker -> when it started
    kinds = [(serve_one, port, "API")] * count + [(serve_ui_one, ui_port, "3D app")] * ui_count

    # The parent-death signal follows the thread that started a worker: start them all from this
    # one, which lives as long as the workers should.
    def start(kind: tuple) -> multiprocessing.process.BaseProcess:
        target, target_port, name = kind
        process = _spawn.Process(target=target, args=(host, target_port, os.getpid()), name=f"tidysim-{name}")
        process.start()
        started[process] = time.monotonic()
        return process

    workers = [start(kind) for kind in kinds]
    try:
        while not stop.is_set():
            multiprocessing.connection.wait([w.sentinel for w in workers], timeout=0.5)
            for i, worker in enumerate(workers):
                if worker.is_alive() or stop.is_set():
                    continue
                name = kinds[i][2]
                if (worker.exitcode or 0) > 0 and time.monotonic() - started[worker] < STARTUP_GRACE_SECONDS:
                    raise WorkerFailed(f"{name} worker exited with status {worker.exitcode} while starting; see its error above")
                log.warning("%s worker %s exited with status %s; starting another", name, worker.pid, worker.exitcode)
                workers[i] = start(kinds[i])
    finally:
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(10)
            if worker.is_alive():
                worker.kill()
                worker.join(10)  # reaped here: gone when the supervisor exits, not left a zombie
