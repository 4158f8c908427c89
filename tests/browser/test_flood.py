"""A flood of websocket connections that never redeem a ticket (issue: the simulator stalled
without credentials) neither holds viser's threads nor keeps a real participant out: waiting
connections are capped per address and in total, and closed after a short idle time."""

from __future__ import annotations

import dataclasses
import sys

from tests.kit.driver import join_study, wait_for_scene, wait_until
from tests.kit.flood import SilentSockets

ONE_ATTACKER = "127.0.0.2"
MANY_ATTACKERS = [f"127.0.1.{i}" for i in range(1, 101)]


def threads_waiting_on_a_browser() -> int:
    """Threads inside viser's blocking browser round trips (localStorage, render)."""
    waiting = 0
    for frame in sys._current_frames().values():
        while frame is not None:
            if frame.f_code.co_name in ("get_item", "get_render") and "viser" in frame.f_code.co_filename:
                waiting += 1
                break
            frame = frame.f_back
    return waiting


def test_first_scene_loads_with_200_silent_sockets_open(stack, page) -> None:
    guard = stack.study_ui.guard
    default = guard.limits
    # The app's own idle time (20 s): opening 200 sockets on a busy machine takes seconds, and the
    # silent tabs' views must still be there when counted below.
    guard.limits = dataclasses.replace(default, per_address=8, total=64, idle_seconds=20.0)
    study = stack.create_study("flood", ["abstract_1"])
    try:
        with SilentSockets(stack.ui.get_port()) as flood:
            flood.open(100, [ONE_ATTACKER], speak=True)  # silent: one camera message, then nothing
            flood.open(50, MANY_ATTACKERS[:50], speak=True)
            flood.open(50, MANY_ATTACKERS[50:], speak=False)  # idle: not a single message
            # 100 from one address keep at most 8; then 108 waiting in total keep at most 64.
            wait_until(lambda: guard.closed >= 200 - 64, what="the flood capped")
            assert guard.waiting <= 64
            assert guard.waiting_from(ONE_ATTACKER) <= 8

            def speaking() -> list:
                return [v for v in list(stack.study_ui.views.values()) if v.participant_id is None]

            wait_until(lambda: len(speaking()) >= 8, what="the silent tabs' views started")
            assert threads_waiting_on_a_browser() == 0

            participant = join_study(page, stack, study, "flood-participant")
            view = wait_for_scene(page, stack, participant, "abstract_1")
            assert view.editor.layout is not None and view.editor.panel.next_button is not None
            assert guard.waiting <= 64 and threads_waiting_on_a_browser() == 0

            # Every socket of the flood is cut: by the caps or after the idle time.
            wait_until(lambda: flood.closed_by_server() == 200, timeout=90, what="every silent socket closed")
            assert guard.waiting == 0
            # The participant was admitted: the guard never closes their tab.
            assert not view.closed and stack.view_of(participant) is view
    finally:
        guard.limits = default
