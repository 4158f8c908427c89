"""The in-process API client of `tidysim simulate` and simulated raters."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

from server.config import Settings
from server.inprocess import ApiClient


def test_the_client_works_where_the_calling_thread_already_runs_an_event_loop(settings: Settings) -> None:
    """A notebook, or Playwright's sync API in the same process, keeps a loop running in the main
    thread: a client that ran its own loop there refused every request."""
    from server.main import create_app

    async def inside_a_running_loop() -> tuple[int, int]:
        with ApiClient(create_app(settings)) as client:
            return client.get("/healthz").status_code, client.get("/api/participant/me").status_code

    # In a fresh thread: the test's own thread may already run a loop (after the browser tests).
    with ThreadPoolExecutor(1) as thread:
        assert thread.submit(asyncio.run, inside_a_running_loop()).result() == (200, 401)
