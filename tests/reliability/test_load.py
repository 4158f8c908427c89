"""200+ participants at once over a real uvicorn server on loopback, on SQLite and PostgreSQL.

Each enrols, arranges two scenes with a debounced autosave per drag (a few saves per second)
and submits, then finishes. Afterwards, read from the tables directly: every acknowledged write
is stored exactly as sent, one participant per external id, one arrangement row per scene, no
duplicated placements, every participant finished. Latency figures are printed here and measured
properly (server in its own process) by benchmarks/bench_load.py.
"""

from __future__ import annotations

import pytest

from server import crud
from server.db import session_scope
from tests.kit.harness import ServerProcess, run_async
from tests.kit.workload import (
    Workload,
    check_acknowledged_writes_present,
    new_logs,
    percentile,
    run_participants,
    stored_state,
)

PARTICIPANTS = 200
DRAGS = 2  # per scene: 2 autosaves + the submit, so 6 saves a participant
STUDY, SCENES = "load", ["abstract_1", "dining"]

pytestmark = pytest.mark.reliability


@pytest.fixture
def load_study(settings) -> str:
    with session_scope(settings) as session:
        crud.ensure_study(session, STUDY, SCENES)
    return STUDY


def test_many_participants_at_once_lose_and_duplicate_nothing(settings, load_study: str, server_process: ServerProcess) -> None:
    # The server in its own process, as deployed (and not sharing this process's GIL with the clients)
    server_process.start()
    workload = Workload(STUDY, SCENES, drags_per_scene=DRAGS, save_interval=0.3, retry_for=300)
    logs = run_async(run_participants(server_process.url, workload, new_logs(PARTICIPANTS), arrival_window=3.0))
    server_process.stop()
    refusals = [r for log in logs for r in log.refusals]
    assert not refusals, refusals[:5]
    stored = stored_state(settings.database_url, STUDY)
    assert len(stored) == PARTICIPANTS
    problems = check_acknowledged_writes_present(logs, stored)
    assert not problems, problems[:10]
    for log in logs:
        assert log.finished and stored[log.external_id]["state"] == "finished"
        for scene_id, scene_log in log.scenes.items():
            row = stored[log.external_id]["scenes"][scene_id]
            # every save was applied exactly once: the revision counts them
            assert row["state"] == "submitted" and row["seq"] == row["revision"] == scene_log.applied == DRAGS + 1
            assert row["placements"] == scene_log.sent[DRAGS + 1]  # exactly as sent, in order
    latencies = [t for log in logs for t in log.latencies]
    print(
        f"\n{PARTICIPANTS} participants, {len(latencies)} saves: p50 {1000 * percentile(latencies, 0.5):.0f} ms, "
        f"p99 {1000 * percentile(latencies, 0.99):.0f} ms, retries {sum(log.retries for log in logs)}"
    )
