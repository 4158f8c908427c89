"""Researcher jobs off the serving process (server/jobs.py)."""

from __future__ import annotations

import os
import signal
from concurrent.futures.process import BrokenProcessPool

import pytest

from server.jobs import run_in_background


def test_a_job_runs_in_another_process_at_the_lowest_priority() -> None:
    pid, niceness = run_in_background(os.getpid), run_in_background(os.nice, 0)
    assert pid != os.getpid() and niceness == 19
    assert run_in_background(os.sched_getscheduler, 0) == os.SCHED_IDLE  # preempted by any waking process
    assert os.sched_getscheduler(0) != os.SCHED_IDLE  # the calling process keeps its own


def test_a_job_s_error_reaches_the_caller() -> None:
    with pytest.raises(FileNotFoundError, match="no-such-file"):
        run_in_background(os.stat, "/no-such-file")


def test_the_background_process_is_kept_and_replaced_when_it_dies() -> None:
    first = run_in_background(os.getpid)
    assert run_in_background(os.getpid) == first  # torch and the model code imported once
    os.kill(first, signal.SIGKILL)
    with pytest.raises(BrokenProcessPool):
        run_in_background(os.getpid)
    assert run_in_background(os.getpid) not in (first, os.getpid())
