"""Faults: the server process killed mid write storm, and the database gone for a few seconds.

SIGKILL (both databases): participants autosave as fast as the server answers; once a few
hundred saves are acknowledged the server process is killed with SIGKILL. While it is down the
tables are read directly: every acknowledged save is there, and every arrangement holds exactly
the placements sent with its stored seq (a save is all or nothing, never half-written). The
server is restarted on the same database and port; the clients, which kept retrying their
pending save with the same seq, go on and finish, and the final state is what they sent last.

Database outage: a private PostgreSQL cluster (never the shared server) is stopped while
participants autosave. Requests are answered 503 with Retry-After and a sentence saying the
database is unavailable (no stack trace, no token); when the cluster is back the same server
process serves again by itself (stale pooled connections are replaced), and the autosaving
participants lose nothing.
"""

from __future__ import annotations

import asyncio
import copy
import json
import socket
import threading
from urllib.parse import urlsplit

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.exc import TimeoutError as PoolTimeout

from server import crud
from server.config import Settings
from server.db import engine_for, session_scope, upgrade
from tests.kit.api import LiveServer
from tests.kit.harness import HTTP_TIMEOUT, PrivateCluster, ServerProcess, run_async, wait_until
from tests.kit.workload import (
    Workload,
    acknowledged_saves,
    check_acknowledged_writes_present,
    client,
    new_logs,
    stored_state,
)

STUDY, SCENES = "faults", ["abstract_1", "dining"]
STORM_PARTICIPANTS = 20
KILL_AFTER_SAVES = 150
STORM_DRAGS = 12

pytestmark = pytest.mark.reliability


def make_study(settings: Settings) -> None:
    with session_scope(settings) as session:
        crud.ensure_study(session, STUDY, SCENES)


def assert_converged(logs, stored: dict, saves_per_scene: int) -> None:
    problems = check_acknowledged_writes_present(logs, stored)
    assert not problems, problems[:10]
    for log in logs:
        assert not log.refusals, log.refusals
        assert log.finished and stored[log.external_id]["state"] == "finished", log.external_id
        for scene_id, scene_log in log.scenes.items():
            row = stored[log.external_id]["scenes"][scene_id]
            # each seq was stored exactly once, by the first try or a retry
            assert row["state"] == "submitted" and row["seq"] == row["revision"] == saves_per_scene
            assert row["placements"] == scene_log.sent[saves_per_scene]


def test_sigkill_mid_write_storm_loses_no_acknowledged_write(settings: Settings, server_process: ServerProcess) -> None:
    make_study(settings)
    server_process.start()
    workload = Workload(STUDY, SCENES, drags_per_scene=STORM_DRAGS, save_interval=0.0, retry_for=90)
    logs = new_logs(STORM_PARTICIPANTS, "storm")
    seen_while_down: dict = {}

    async def killer() -> None:
        while acknowledged_saves(logs) < KILL_AFTER_SAVES:
            await asyncio.sleep(0.01)
        server_process.kill()
        # No await from here to the restart: no client runs, so nothing changes the logs.
        seen_while_down["logs"] = copy.deepcopy(logs)
        seen_while_down["stored"] = stored_state(settings.database_url, STUDY)
        engine_for(settings.database_url).dispose()
        await asyncio.to_thread(server_process.start)

    async def storm() -> None:
        async with client(server_process.url, STORM_PARTICIPANTS) as http:
            await asyncio.gather(killer(), *(workload.participant(http, log) for log in logs))

    run_async(storm())

    before = seen_while_down["logs"]
    assert any(not all(s.submitted for s in log.scenes.values()) for log in before), "the kill came after the storm"
    problems = check_acknowledged_writes_present(before, seen_while_down["stored"])
    assert not problems, problems[:10]
    assert sum(log.retries for log in logs) > 0, "no client noticed the kill"
    assert_converged(logs, stored_state(settings.database_url, STUDY), saves_per_scene=STORM_DRAGS + 1)


# --- the database unavailable ---------------------------------------------------------------


def test_database_outage_is_503_and_recovers_by_itself(private_postgres: PrivateCluster, tmp_path) -> None:
    with create_engine(private_postgres.url, isolation_level="AUTOCOMMIT").connect() as conn:
        conn.execute(text("CREATE DATABASE tidysim"))
    url = private_postgres.url.rsplit("/", 1)[0] + "/tidysim"
    upgrade(url)
    settings = Settings(database_url=url, data_dir=tmp_path, enrol_rate_per_minute=1_000_000, auto_upgrade=False)
    make_study(settings)
    server = LiveServer(settings)
    try:
        _outage_while_autosaving(server.url, private_postgres, settings)
    finally:
        server.stop()
        engine_for(url).dispose()


def _outage_while_autosaving(base_url: str, cluster: PrivateCluster, settings: Settings) -> None:
    workload = Workload(STUDY, SCENES, drags_per_scene=25, save_interval=0.1, retry_for=60)
    logs = new_logs(6, "outage")
    probe_token: dict = {}
    outage: dict = {}

    async def participants() -> None:
        async with client(base_url, len(logs)) as http:
            await asyncio.gather(*(workload.participant(http, log) for log in logs))

    background = threading.Thread(target=lambda: asyncio.run(participants()))
    with httpx.Client(base_url=base_url, timeout=HTTP_TIMEOUT) as http:
        enrol = http.post(f"/api/studies/{STUDY}/enrol", json={"consent": True})
        probe_token["token"] = enrol.json()["token"]
        headers = {"Authorization": f"Bearer {probe_token['token']}"}
        background.start()
        wait_until(lambda: acknowledged_saves(logs) >= 20, 60, "the first autosaves")
        cluster.stop()
        retries_before = sum(log.retries for log in logs)
        answers = {
            "save": http.put("/api/participant/scenes/dining/draft", json={"seq": 1, "placements": []}, headers=headers),
            "me": http.get("/api/participant/me", headers=headers),
            "enrol": http.post(f"/api/studies/{STUDY}/enrol", json={"consent": True}),
            "health": http.get("/healthz"),
        }
        # the autosavers are being refused too (they retry): the outage is real for them
        wait_until(lambda: sum(log.retries for log in logs) >= retries_before + 10, 30, "clients retrying during the outage")
        outage["acknowledged"] = acknowledged_saves(logs)
        cluster.start()
        wait_until(lambda: http.get("/healthz").status_code == 200, 60, "the server to serve again")
        after = [
            http.put("/api/participant/scenes/dining/draft", json={"seq": s, "placements": []}, headers=headers)
            for s in range(1, 21)
        ]
    background.join(120)
    assert not background.is_alive()

    for name, r in answers.items():
        assert r.status_code == 503, (name, r.status_code, r.text)
        assert r.headers.get("retry-after") == "2", name
        detail = r.json()["detail"]
        assert "database is unavailable" in detail and "Traceback" not in detail and probe_token["token"] not in detail
    assert [r.status_code for r in after] == [200] * 20, [r.text for r in after if r.status_code != 200]
    assert all(r.json()["applied"] for r in after)
    assert acknowledged_saves(logs) > outage["acknowledged"], "no save succeeded after the outage"
    assert_converged(logs, stored_state(settings.database_url, STUDY), saves_per_scene=26)


def test_an_exhausted_connection_pool_is_503_not_500(client, monkeypatch) -> None:
    """Found by benchmarks/bench_load.py: with more requests waiting for a pooled connection than
    the pool holds, SQLAlchemy's pool TimeoutError escaped as a 500 (and a traceback)."""

    def exhausted(*_args, **_kwargs) -> None:
        raise PoolTimeout("QueuePool limit of size 10 overflow 30 reached, connection timed out, timeout 10.00")

    monkeypatch.setattr(crud, "participant_for_token", exhausted)
    r = client.get("/api/participant/me", headers={"Authorization": "Bearer tsp_x"})
    assert r.status_code == 503 and r.headers["retry-after"] == "2"
    assert "database is unavailable" in r.json()["detail"] and "QueuePool" not in r.text


def test_a_connection_dropped_mid_request_changes_nothing_and_the_participant_resumes(settings: Settings) -> None:
    """A network drop while a save is on the wire (half the body sent, then the socket closed):
    nothing of it is applied; the participant reconnects with the same token, reads back the
    last acknowledged draft with its seq, and carries on from there."""

    make_study(settings)
    server = LiveServer(settings)
    try:
        with httpx.Client(base_url=server.url, timeout=HTTP_TIMEOUT) as http:
            token = http.post(f"/api/studies/{STUDY}/enrol", json={"consent": True}).json()["token"]
            headers = {"Authorization": f"Bearer {token}"}
            first = [{"object": "box_red_s", "x": 0.1, "y": 0.1, "yaw": 0.0}]
            assert http.put(
                "/api/participant/scenes/abstract_1/draft", json={"seq": 1, "placements": first}, headers=headers
            ).json()["applied"]
            body = json.dumps({"seq": 2, "placements": [{"object": "box_red_s", "x": -0.2, "y": 0.0, "yaw": 1.0}]}).encode()
            host, port = urlsplit(server.url).hostname, urlsplit(server.url).port
            with socket.create_connection((host, port), timeout=10) as sock:
                sock.sendall(
                    f"PUT /api/participant/scenes/abstract_1/draft HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {token}\r\n"
                    f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n".encode()
                    + body[: len(body) // 2]
                )
            # reconnect: the draft is the acknowledged one, and its seq tells the client where it is
            resumed = http.get("/api/participant/scenes/abstract_1", headers=headers).json()["arrangement"]
            assert resumed["seq"] == 1 and resumed["revision"] == 1
            assert [(p["object"], p["x"], p["y"]) for p in resumed["placements"]] == [("box_red_s", 0.1, 0.1)]
            retry = http.put(
                "/api/participant/scenes/abstract_1/draft", content=body, headers={**headers, "Content-Type": "application/json"}
            )
            assert retry.json() == {"seq": 2, "revision": 2, "applied": True, "state": "draft"}
    finally:
        server.stop()
