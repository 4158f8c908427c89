"""The rating view's autosaver without a browser: a slider drag becomes one save of the latest
value, seqs rise above the stored ones, a lost connection is retried without losing the newest
value, and a newer seq saved elsewhere (another tab) is overtaken."""

from __future__ import annotations

import threading

from server.ui.api_client import ApiRejected, ApiUnavailable
from server.ui.rating import RatingSaver
from tests.kit.driver import wait_until


class FakeRaterApi:
    """Stores like the REST server: a seq not above the stored one is not applied."""

    def __init__(self, stored_seq: dict[str, int] | None = None, outages: int = 0) -> None:
        self.stored: dict[str, tuple[int, float]] = {k: (v, 0.0) for k, v in (stored_seq or {}).items()}
        self.calls: list[tuple[str, int, float]] = []
        self.outages = outages
        self.lock = threading.Lock()

    def rate(self, item_id: str, seq: int, rating: float) -> dict:
        with self.lock:
            self.calls.append((item_id, seq, rating))
            if self.outages > 0:
                self.outages -= 1
                raise ApiUnavailable("connection refused")
            old_seq, old_rating = self.stored.get(item_id, (0, None))
            if seq <= old_seq:
                return {"item_id": item_id, "seq": old_seq, "rating": old_rating, "applied": False}
            self.stored[item_id] = (seq, rating)
            return {"item_id": item_id, "seq": seq, "rating": rating, "applied": True}


def test_a_drag_is_saved_once_with_the_latest_value() -> None:
    api, states = FakeRaterApi({"a": 4}), []
    saver = RatingSaver(api, {"a": 4}, states.append)
    for value in (5.0, 5.5, 6.0, 6.5, 7.0):  # one drag, faster than the debounce
        saver.changed("a", value)
    assert saver.flush()
    assert api.stored["a"] == (5, 7.0) and api.calls == [("a", 5, 7.0)]
    saver.changed("a", 2.0)
    assert saver.flush() and api.stored["a"] == (6, 2.0)
    # flush() returns once stored; the saver thread reports "saved" just after
    wait_until(lambda: states[-1] == "saved", what="the saved state")
    saver.stop()


def test_lost_connection_is_retried_and_the_newest_value_wins() -> None:
    api, states = FakeRaterApi(outages=2), []
    saver = RatingSaver(api, {}, states.append)
    saver.changed("a", 3.0)
    saver.changed("b", 8.0)
    assert saver.flush(timeout=20)
    assert api.stored == {"a": (1, 3.0), "b": (1, 8.0)} and "reconnecting" in states
    wait_until(lambda: states[-1] == "saved", what="the saved state")  # reported just after flush() returns
    saver.stop()


def test_a_newer_seq_from_another_tab_is_overtaken() -> None:
    api = FakeRaterApi({"a": 9})  # another tab saved up to seq 9; this one loaded seq 2
    saver = RatingSaver(api, {"a": 2}, lambda state: None)
    saver.changed("a", 6.0)
    assert saver.flush()
    assert api.stored["a"] == (10, 6.0)
    saver.stop()


def test_refused_after_submit_stops_saving() -> None:
    class Submitted(FakeRaterApi):
        def rate(self, item_id: str, seq: int, rating: float) -> dict:
            raise ApiRejected(409, "these ratings have already been submitted")

    states: list[str] = []
    saver = RatingSaver(Submitted(), {}, states.append)
    saver.changed("a", 1.0)
    assert saver.flush()
    assert "stopped" in states and states[-1] != "saved"
    saver.stop()
