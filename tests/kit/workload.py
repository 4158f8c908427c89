"""Simulated participants over HTTP, shared by the reliability tests and benchmarks/bench_load.py.

A participant enrols, then per scene drags objects one at a time. Like the browser's autosaver,
it saves the whole arrangement after a drag, debounced: at most one save in flight and at most
one save per `save_interval` seconds. Every save carries the next sequence number of that scene;
a save that fails (connection refused or reset, 5xx) is retried with the *same* seq and body, so
a save that was committed but whose answer was lost is answered `applied: false` on retry and
nothing is written twice. The client records what the server acknowledged, which the tests
compare with what is stored.
"""

from __future__ import annotations

import asyncio
import random
import time
from dataclasses import dataclass, field

import httpx
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models as m
from server.db import engine_for
from sim_scenes.catalog import get_scene

RETRY_STATUSES = {500, 502, 503, 504}


class GaveUp(RuntimeError):
    pass


@dataclass
class SceneLog:
    """What one participant sent and what the server acknowledged for one scene."""

    sent: dict[int, list[dict]] = field(default_factory=dict)  # seq -> placements
    acknowledged_seq: int = 0  # the highest seq the server answered 200 for
    applied: int = 0  # saves answered applied: true (each one is a revision)
    submitted: bool = False


@dataclass
class ParticipantLog:
    external_id: str
    token: str = ""
    participant_id: str = ""
    scenes: dict[str, SceneLog] = field(default_factory=dict)
    finished: bool = False
    latencies: list[float] = field(default_factory=list)  # seconds, successful saves
    retries: int = 0
    refusals: list[str] = field(default_factory=list)  # 4xx answers (none expected)


@dataclass
class Workload:
    study: str
    scenes: list[str]
    drags_per_scene: int = 4
    save_interval: float = 0.3  # debounce: a few saves per second while dragging
    retry_for: float = 60.0  # give up on a request after this long
    pause: asyncio.Event | None = None  # while cleared, clients hold their next save

    async def request(self, http: httpx.AsyncClient, log: ParticipantLog, method: str, url: str, **kwargs) -> httpx.Response:
        """Send until answered with something other than a transport error or a 5xx."""
        deadline = time.monotonic() + self.retry_for
        delay = 0.05
        while True:
            try:
                response = await http.request(method, url, **kwargs)
                if response.status_code not in RETRY_STATUSES:
                    return response
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise GaveUp(f"{method} {url}: no answer for {self.retry_for:.0f} s")
            log.retries += 1
            await asyncio.sleep(delay)
            delay = min(delay * 2, 0.5)

    async def save(self, http: httpx.AsyncClient, log: ParticipantLog, scene_id: str, seq: int, submit: bool) -> None:
        scene_log = log.scenes[scene_id]
        kind = "submit" if submit else "draft"
        body = {"seq": seq, "placements": scene_log.sent[seq]}
        headers = {"Authorization": f"Bearer {log.token}"}
        started = time.perf_counter()
        method = "POST" if submit else "PUT"
        r = await self.request(http, log, method, f"/api/participant/scenes/{scene_id}/{kind}", json=body, headers=headers)
        if r.status_code != 200:
            log.refusals.append(f"{kind} {scene_id} seq {seq}: {r.status_code} {r.text[:200]}")
            return
        log.latencies.append(time.perf_counter() - started)
        answer = r.json()
        # applied: false with our own seq means an earlier try was committed and its answer lost
        assert answer["seq"] >= seq, answer
        scene_log.acknowledged_seq = max(scene_log.acknowledged_seq, seq)
        scene_log.applied += answer["applied"]
        scene_log.submitted = scene_log.submitted or (submit and answer["state"] == "submitted")

    async def participant(self, http: httpx.AsyncClient, log: ParticipantLog, start_delay: float = 0.0) -> ParticipantLog:
        rng = random.Random(log.external_id)
        await asyncio.sleep(start_delay)  # arrivals spread out, as from a recruitment platform
        body = {"consent": True, "external_id": log.external_id}
        r = await self.request(http, log, "POST", f"/api/studies/{self.study}/enrol", json=body)
        if r.status_code not in (200, 201):
            log.refusals.append(f"enrol: {r.status_code} {r.text[:200]}")
            return log
        log.token, log.participant_id = r.json()["token"], r.json()["participant_id"]
        for scene_id in self.scenes:
            await self.arrange(http, log, scene_id, rng)
        r = await self.request(http, log, "POST", "/api/participant/finish", headers={"Authorization": f"Bearer {log.token}"})
        log.finished = r.status_code == 200
        if not log.finished:
            log.refusals.append(f"finish: {r.status_code} {r.text[:200]}")
        return log

    async def arrange(self, http: httpx.AsyncClient, log: ParticipantLog, scene_id: str, rng: random.Random) -> None:
        scene = get_scene(scene_id)
        half_w, half_d = scene.surface.width / 2 - 0.02, scene.surface.depth / 2 - 0.02
        poses = {o.id: {"object": o.id, "x": 0.0, "y": 0.0, "yaw": 0.0} for o in scene.objects}
        scene_log = log.scenes.setdefault(scene_id, SceneLog())
        for seq in range(1, self.drags_per_scene + 2):
            dragged = rng.choice(list(poses))  # one object per drag
            poses[dragged] = {
                "object": dragged,
                "x": rng.uniform(-half_w, half_w),
                "y": rng.uniform(-half_d, half_d),
                "yaw": rng.uniform(-3.1, 3.1),
            }
            scene_log.sent[seq] = [dict(p) for p in poses.values()]
            if self.pause is not None:
                await self.pause.wait()
            started = time.monotonic()
            await self.save(http, log, scene_id, seq, submit=seq == self.drags_per_scene + 1)
            await asyncio.sleep(max(0.0, self.save_interval - (time.monotonic() - started)))


def new_logs(count: int, prefix: str = "load") -> list[ParticipantLog]:
    return [ParticipantLog(external_id=f"{prefix}-{i}") for i in range(count)]


def client(base_url: str, count: int) -> httpx.AsyncClient:
    limits = httpx.Limits(max_connections=count + 10, max_keepalive_connections=count + 10)
    return httpx.AsyncClient(base_url=base_url, timeout=30, limits=limits)


async def run_participants(
    base_url: str, workload: Workload, logs: list[ParticipantLog], arrival_window: float = 2.0
) -> list[ParticipantLog]:
    async with client(base_url, len(logs)) as http:
        tasks = [workload.participant(http, log, arrival_window * i / len(logs)) for i, log in enumerate(logs)]
        return list(await asyncio.gather(*tasks))


def acknowledged_saves(logs: list[ParticipantLog]) -> int:
    return sum(scene.applied for log in logs for scene in log.scenes.values())


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1) + 0.5))] if ordered else float("nan")


# --- checking what is stored against what was acknowledged -------------------------------------


def stored_state(database_url: str, study: str) -> dict[str, dict]:
    """external id -> {participants: n, state, scenes: {scene: {seq, revision, state, placements}}},
    read from the tables directly (not through the API under test)."""

    out: dict[str, dict] = {}
    with Session(engine_for(database_url)) as session:
        rows = session.execute(
            select(m.ParticipantRow.external_id, m.ParticipantRow.id, m.ParticipantRow.state)
            .join(m.Study, m.Study.id == m.ParticipantRow.study_id)
            .where(m.Study.name == study)
        ).all()
        for external_id, pk, state in rows:
            entry = out.setdefault(external_id, {"participants": 0, "state": state, "scenes": {}})
            entry["participants"] += 1
            arrangements = session.execute(
                select(
                    m.ArrangementRow.id,
                    m.SceneDefinition.scene_id,
                    m.ArrangementRow.seq,
                    m.ArrangementRow.revision,
                    m.ArrangementRow.state,
                )
                .join(m.SceneDefinition, m.SceneDefinition.id == m.ArrangementRow.scene_pk)
                .where(m.ArrangementRow.participant_id == pk)
            ).all()
            for arrangement_id, scene_id, seq, revision, arrangement_state in arrangements:
                placements = session.execute(
                    select(m.PlacementRow.object_id, m.PlacementRow.x, m.PlacementRow.y, m.PlacementRow.yaw)
                    .where(m.PlacementRow.arrangement_id == arrangement_id)
                    .order_by(m.PlacementRow.id)
                ).all()
                scene = entry["scenes"].setdefault(scene_id, {"rows": 0})
                scene.update(
                    seq=seq,
                    revision=revision,
                    state=arrangement_state,
                    placements=[{"object": o, "x": x, "y": y, "yaw": yaw} for o, x, y, yaw in placements],
                )
                scene["rows"] += 1
    return out


def poses_of(placements: list[dict]) -> dict[str, tuple[float, float, float]]:
    return {p["object"]: (p["x"], p["y"], p.get("yaw", 0.0)) for p in placements}


def check_acknowledged_writes_present(logs: list[ParticipantLog], stored: dict[str, dict]) -> list[str]:
    """Problems found: every acknowledged save must be stored (the stored seq is at least the
    acknowledged one, and the stored placements are exactly those sent with the stored seq:
    nothing half-written, nothing mixed), one participant per external id, one arrangement row
    per scene."""
    problems = []
    for log in logs:
        entry = stored.get(log.external_id)
        if entry is None:
            if log.token:
                problems.append(f"{log.external_id}: enrolment acknowledged but not stored")
            continue
        if entry["participants"] != 1:
            problems.append(f"{log.external_id}: {entry['participants']} participant rows")
        for scene_id, scene_log in log.scenes.items():
            row = entry["scenes"].get(scene_id)
            if row is None or row["rows"] != 1:
                problems.append(f"{log.external_id}/{scene_id}: {0 if row is None else row['rows']} arrangement rows")
                continue
            if row["seq"] < scene_log.acknowledged_seq:
                problems.append(
                    f"{log.external_id}/{scene_id}: acknowledged seq {scene_log.acknowledged_seq}, stored {row['seq']}"
                )
                continue
            if row["seq"] == 0:
                continue
            expected = scene_log.sent.get(row["seq"])
            if expected is None or poses_of(row["placements"]) != poses_of(expected) or len(row["placements"]) != len(expected):
                problems.append(f"{log.external_id}/{scene_id}: stored placements are not those sent with seq {row['seq']}")
    return problems
