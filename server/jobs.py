"""CPU-bound researcher work (generating a rating round) off the serving process.

Run in a thread of the study server, such work held the GIL for a minute and participants'
saves queued behind it; run at the CLI's normal priority, it took both cores from the server on
the same machine. So it runs in a child process of its own (spawned: forking a threaded server
is unsafe), on one core, at the lowest priority (SCHED_IDLE): the study server's requests preempt
it at once.
The process is started by the first job and kept for the next ones (torch, the model code and
the word vectors are imported once); it runs one job at a time and ends with its parent.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

T = TypeVar("T")
_pool: ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()


def _lowest_priority() -> None:
    # SCHED_IDLE: any other process that wakes up takes the core at once. Under SCHED_BATCH the
    # job kept a core for the rest of its time slice (a few ms) each time a server thread or
    # database backend woke, several times per save: PostgreSQL saves' p99 rose 3.75x while a
    # rating round was generated. nice 19 where SCHED_IDLE is missing (and for the share of a
    # busy core). One thread: torch would otherwise spread over both cores.
    if hasattr(os, "SCHED_IDLE"):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    os.nice(19)
    os.environ["OMP_NUM_THREADS"] = "1"  # before torch is imported in this process
    import torch  # noqa: PLC0415 torch only where a network runs

    torch.set_num_threads(1)


def _start_worker(parent: int) -> None:
    # A thread watches the parent (PR_SET_PDEATHSIG would fire when the submitting thread ends,
    # and a request's thread may end long before the server).
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    _lowest_priority()


def _background_pool() -> ProcessPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            context = multiprocessing.get_context("spawn")
            _pool = ProcessPoolExecutor(max_workers=1, mp_context=context, initializer=_start_worker, initargs=(os.getpid(),))
        return _pool


def run_in_background(fn: Callable[..., T], *args: Any) -> T:
    """`fn(*args)` in the background process at the lowest priority; its result or its
    exception. `fn`, its arguments and its result must be picklable (a module-level function).
    A background process that died (killed, out of memory) is replaced by the next job."""
    global _pool
    pool = _background_pool()
    try:
        return pool.submit(fn, *args).result()
    except BrokenProcessPool:
        with _pool_lock:
            if _pool is pool:
                _pool = None
        raise
