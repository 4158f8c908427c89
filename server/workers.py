"""`tidysim serve --workers N`: N REST API processes on one port.

Each worker opens a listening socket of its own on the same address (SO_REUSEPORT), and the kernel
spreads new connections over them. uvicorn's own `workers=N` shares one socket instead, and the
worker that wakes first accepts every pending connection: measured here, 20 keep-alive clients
often all landed on one of two workers, which then did all the work (docs/benchmarks.md).
All state is in the database, so any worker may answer any request; the parent process keeps the
workers running (a worker that dies is started again) and stops them on SIGINT / SIGTERM.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import signal
import socket
import threading
import time

log = logging.getLogger("tidysim")

# A worker that exits with an error this soon is broken (e.g. the schema is out of date) and would
# fail the same way again: stop. One killed by a signal, or failing later, is started again.
STARTUP_GRACE_SECONDS = 20.0
_spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no threads or sockets inherited


def reuse_port_socket(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((host, port))
    sock.listen(2048)
    return sock


def serve_one(host: str, port: int) -> None:
    """One worker: the app from the environment's settings (TIDYSIM_*), on its own socket."""
    import uvicorn

    config = uvicorn.Config("server.main:create_app", factory=True, host=host, port=port, log_level="warning")
    uvicorn.Server(config).run(sockets=[reuse_port_socket(host, port)])


class WorkerFailed(RuntimeError):
    pass


def serve_workers(host: str, port: int, count: int, stop: threading.Event | None = None) -> None:
    """Run `count` workers until SIGINT / SIGTERM (or `stop` is set)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
    started: dict[int, float] = {}

    def start() -> multiprocessing.process.BaseProcess:
        process = _spawn.Process(target=serve_one, args=(host, port), name="tidysim-api")
        process.start()
        started[process.pid] = time.monotonic()
        return process

    workers = [start() for _ in range(count)]
    try:
        while not stop.is_set():
            multiprocessing.connection.wait([w.sentinel for w in workers], timeout=0.5)
            for i, worker in enumerate(workers):
                if worker.is_alive() or stop.is_set():
                    continue
                if worker.exitcode > 0 and time.monotonic() - started[worker.pid] < STARTUP_GRACE_SECONDS:
                    raise WorkerFailed(f"an API worker exited with status {worker.exitcode} while starting; see its error above")
                log.warning("API worker %s exited with status %s; starting another", worker.pid, worker.exitcode)
                workers[i] = start()
    finally:
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(10)
            if worker.is_alive():
                worker.kill()
