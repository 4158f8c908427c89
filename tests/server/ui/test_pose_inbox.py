"""The tab's pose streams (server/ui/editor.py PoseInbox): applied at once and in order while the
editor's lock is free; queued, collapsed and applied by one pool thread while it is held."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from server.ui.editor import PoseInbox
from tests.kit.harness import run_async


@dataclass
class Event:
    phase: str
    n: int


def offer_all(inbox: PoseInbox, applied: list, events: list[tuple[str, Event]]) -> None:
    def handler(object_id: str, event: Event) -> None:
        applied.append((object_id, event.phase, event.n))

    async def offer() -> None:  # as viser's event loop awaits async callbacks: one after another
        for object_id, event in events:
            await inbox.offer(handler, object_id, event)

    # A loop of its own in a thread of its own: in a test process that ran browser tests,
    # Playwright's event loop is running in the main thread, where asyncio.run refuses to start.
    run_async(offer())


STREAM = [
    ("cup", Event("start", 0)),
    ("cup", Event("update", 1)),
    ("cup", Event("update", 2)),
    ("plate", Event("update", 3)),
    ("cup", Event("update", 4)),
    ("cup", Event("end", 5)),
]


def test_a_free_lock_applies_every_update_at_once_in_order() -> None:
    lock, applied = threading.RLock(), []
    with ThreadPoolExecutor(max_workers=2) as pool:
        offer_all(PoseInbox(lock, pool), applied, STREAM)
        assert [n for *_, n in applied] == [0, 1, 2, 3, 4, 5]  # applied before offer returned


def test_a_held_lock_queues_updates_collapsing_each_objects_run_into_its_newest() -> None:
    lock, applied = threading.RLock(), []
    holding, release = threading.Event(), threading.Event()

    def hold() -> None:  # a click being handled on the pool
        with lock:
            holding.set()
            release.wait()

    with ThreadPoolExecutor(max_workers=4) as pool:
        pool.submit(hold)
        holding.wait()
        inbox = PoseInbox(lock, pool)
        try:
            offer_all(inbox, applied, STREAM)
            assert applied == []
        finally:
            release.set()  # else a failed assertion leaves the pool's shutdown waiting forever
    # start kept; updates 1, 2 collapse into 2; plate's 3; cup's 4 superseded by its end
    assert applied == [("cup", "start", 0), ("cup", "update", 2), ("plate", "update", 3), ("cup", "end", 5)]
    offer_all(inbox, applied, [("cup", Event("start", 6))])  # the lock is free again: applied at once
    assert applied[-1] == ("cup", "start", 6)


class HeldExecutor:
    """Keeps what is submitted until run(): a drain that has not been scheduled yet (a busy
    machine), which is when a click may be handled first."""

    def __init__(self) -> None:
        self.submitted: list = []

    def submit(self, fn) -> None:
        self.submitted.append(fn)

    def run(self) -> None:
        while self.submitted:
            self.submitted.pop(0)()


def test_pending_updates_applied_by_a_click_before_the_drain_runs() -> None:
    lock, applied, pool = threading.RLock(), [], HeldExecutor()
    inbox = PoseInbox(lock, pool)
    with lock:  # a click being handled: the stream queues, its drain waits for the pool
        offer_all(inbox, applied, STREAM)
        assert applied == [] and len(pool.submitted) == 1
        inbox.apply_pending()  # e.g. "Next scene", before it reads the layout
        assert applied == [("cup", "start", 0), ("cup", "update", 2), ("plate", "update", 3), ("cup", "end", 5)]
    pool.run()  # the drain finds nothing left and hands the stream back
    assert len(applied) == 4
    offer_all(inbox, applied, [("cup", Event("start", 6))])
    assert applied[-1] == ("cup", "start", 6) and pool.submitted == []  # applied at once again
