"""CPU-bound researcher work (generating a rating round) off the serving process.

Run in a thread of the study server, such work held the GIL for a minute and participants'
saves queued behind it; run at the CLI's normal priority, it took both cores from the server on
the same machine. So it runs in a child process of its own (spawned: forking a threaded server
is unsafe), on one core, at the lowest priority: the study server's requests preempt it at once.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def _lowest_priority() -> None:
    # SCHED_BATCH: a CPU-bound process that never preempts another on wake-up; nice 19: the
    # smallest share of a busy core. One thread: torch would otherwise spread over both cores.
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    os.nice(19)
    os.environ["OMP_NUM_THREADS"] = "1"  # before torch is imported in this process
    import torch

    torch.set_num_threads(1)


def run_in_background(fn: Callable[..., T], *args: Any) -> T:
    """`fn(*args)` in a child process at the lowest priority; its result or its exception.
    `fn`, its arguments and its result must be picklable (a module-level function)."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=context, initializer=_lowest_priority) as pool:
        return pool.submit(fn, *args).result()
