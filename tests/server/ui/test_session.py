"""Autosaving (sequence numbers, debounce, retries) and the finish message,
without a browser: a fake participant API records what would have been sent."""

from __future__ import annotations

import threading

import pytest

from server.ui.api_client import ApiRejected, ApiUnavailable
from server.ui.app import finish_html
from server.ui.session import Autosaver, Layout
from sim_scenes.catalog import get_scene
from tests.kit.driver import wait_until


class FakeApi:
    def __init__(self, stored_seq: int = 0) -> None:
        self.stored_seq = stored_seq
        self.saves: list[tuple[int, list[dict]]] = []
        self.unavailable = 0  # the next N calls fail as if the API were down
        self.lock = threading.Lock()

    def save_draft(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        with self.lock:
            if self.unavailable:
                self.unavailable -= 1
                raise ApiUnavailable("down")
            applied = seq > self.stored_seq
            if applied:
                self.stored_seq = seq
                self.saves.append((seq, placements))
            return {"seq": self.stored_seq, "applied": applied}

    def submit(self, scene_id: str, seq: int, placements: list[dict]) -> dict:
        if any(not p["placed"] for p in placements):
            raise ApiRejected(422, "every object must be placed")
        self.saves.append((seq, placements))
        return {"seq": seq, "state": "submitted"}


@pytest.fixture
def arrangement() -> Layout:
    return Layout(get_scene("dining"))


def make_saver(api: FakeApi, arrangement: Layout, stored_seq: int = 0) -> tuple[Autosaver, list[str]]:
    statuses: list[str] = []
    return Autosaver(api, "dining", stored_seq, arrangement.placements, statuses.append), statuses


def test_changes_are_coalesced_and_saved_with_increasing_seq(arrangement: Layout) -> None:
    api = FakeApi(stored_seq=4)
    saver, statuses = make_saver(api, arrangement, stored_seq=4)
    try:
        for _ in range(5):  # a burst of changes within the debounce window: one save
            arrangement.place("plate")
            saver.changed()
        wait_until(lambda: api.saves and statuses[-1] == "saved", what="the burst saved")
        assert [seq for seq, _ in api.saves] == [5]
        arrangement.place("fork")
        saver.changed()
        wait_until(lambda: len(api.saves) == 2, what="the second change saved")
        seq, placements = api.saves[-1]
        assert seq == 6 and {p["object"] for p in placements if p["placed"]} == {"plate", "fork"}
    finally:
        saver.stop()


def test_unavailable_api_is_retried_until_stored(arrangement: Layout) -> None:
    api = FakeApi()
    api.unavailable = 2
    saver, statuses = make_saver(api, arrangement)
    try:
        arrangement.place("plate")
        saver.changed()
        # The fake API records the save before answering; "saved" is reported after the answer.
        wait_until(lambda: api.saves and statuses[-1] == "saved", what="the save after two failures")
        assert "reconnecting" in statuses
        assert api.saves[0][0] == 1
    finally:
        saver.stop()


def test_a_newer_seq_elsewhere_makes_the_saver_continue_above_it(arrangement: Layout) -> None:
    api = FakeApi(stored_seq=0)
    saver, statuses = make_saver(api, arrangement)
    try:
        api.stored_seq = 9  # an older tab saved meanwhile
        arrangement.place("plate")
        saver.changed()
        # Done once "saved" is reported: the saver takes its seq from the answer after the fake
        # API has recorded the save.
        wait_until(lambda: api.saves and statuses[-1] == "saved", what="the save above the other tab's seq")
        assert api.saves[0][0] == 10 and saver.seq == 10
    finally:
        saver.stop()


def test_flush_saves_pending_changes_now_and_submit_needs_every_object(arrangement: Layout) -> None:
    api = FakeApi()
    saver, _ = make_saver(api, arrangement)
    arrangement.place("plate")
    saver.changed()
    assert saver.flush() and api.saves[-1][0] == 1
    with pytest.raises(ApiRejected):
        saver.submit()
    for object_id in arrangement.inventory:
        arrangement.place(object_id)
    saver2, _ = make_saver(api, arrangement, stored_seq=saver.seq)
    assert saver2.submit()["state"] == "submitted" and api.saves[-1][0] == saver.seq + 1
    saver.stop()


def test_arrangement_resumes_stored_placements_and_clamps(arrangement: Layout) -> None:
    stored = [
        {"object": "plate", "x": 0.1, "y": 0.05, "yaw": 0.5, "placed": True},
        {"object": "fork", "x": 0.0, "y": 0.0, "yaw": 0.0, "placed": False},
    ]
    resumed = Layout(get_scene("dining"), stored)
    assert set(resumed.poses) == {"plate"} and resumed.poses["plate"].yaw == 0.5
    assert "fork" in resumed.inventory and not resumed.complete
    pose = resumed.set_pose("plate", 10.0, 0.0, 0.0)
    assert pose.x < get_scene("dining").surface.width / 2


def test_finish_message_escapes_and_only_links_web_addresses() -> None:
    page = finish_html("<b>C0DE</b>", "javascript:alert(1)")
    assert "&lt;b&gt;C0DE&lt;/b&gt;" in page and "<b>C0DE" not in page and "javascript:" not in page
    page = finish_html(None, "https://app.prolific.com/submissions/complete?cc=X&y=1")
    assert 'href="https://app.prolific.com/submissions/complete?cc=X&amp;y=1"' in page
    assert "close this tab" in finish_html(None, None)
