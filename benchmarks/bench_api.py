"""Autosave + submit throughput and latency over loopback, on SQLite and PostgreSQL.

Starts `tidysim serve`-equivalent uvicorn in a separate process (one worker, as deployed), drives it
from client threads that autosave a dining scene at full speed, then checks the export: every
acknowledged write present, nothing duplicated. In the same run, the reference: the same rows
written with raw SQL through the database driver on the same database, by as many threads (what
the database itself sustains); our throughput is reported as a share of it. Prints a Markdown
table and, with --write, replaces the '## Study server' section of docs/benchmarks.md.

`--during-rating-round`: participants autosaving at a steady pace while `tidysim ratings create`
runs in another process (the researcher job of a study's end), against the same participants on
the idle server in the same run; replaces the '## Saves during a rating round' section.
`--during-import`: the same while `tidysim import` loads a 200-participant study, and while the
same file is imported in one transaction; replaces '## Saves during an import'.

    .venv/bin/python benchmarks/bench_api.py --write
    .venv/bin/python benchmarks/bench_api.py --during-rating-round --write
    .venv/bin/python benchmarks/bench_api.py --during-import --backends sqlite --write
"""

from __future__ import annotations

import argparse
import datetime
import os
import random
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import psycopg
from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section
from model.methods.base import save_method
from server import crud, datasets, model_registry
from server.config import REPO_ROOT, Settings
from server.datasets import dump_json
from server.db import ensure_schema, session_scope
from server.model_commands import fit_method
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import simulate_dataset
from tests.kit import harness
from tests.kit.harness import ServerProcess, free_port

# On the shared machine a server has taken more than the harness's 60 s to start (load 20+).
_wait_until = harness.wait_until
harness.wait_until = lambda condition, timeout, what, interval=0.05: _wait_until(condition, max(timeout, 600), what, interval)

POSTGRES_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def setup_study(database_url: str) -> str:
    settings = Settings(database_url=database_url, auto_upgrade=True)
    ensure_schema(settings)
    with session_scope(settings) as session:
        crud.ensure_study(session, "bench", ["dining"])
        return crud.create_api_key(session, "bench")


def run_clients(base: str, participants: int, saves_each: int) -> dict:
    scene = get_scene("dining")
    latencies: list[float] = []
    acknowledged: dict[str, dict] = {}
    errors: list[str] = []
    lock = threading.Lock()

    def participant(i: int) -> None:
        rng = random.Random(i)
        with httpx.Client(base_url=base, timeout=30) as http:
            token = http.post("/api/studies/bench/enrol", json={"consent": True, "external_id": f"b{i}"}).json()["token"]
            headers = {"Authorization": f"Bearer {token}"}
            mine = []
            for seq in range(1, saves_each + 2):
                poses = [
                    {"object": o.id, "x": rng.uniform(-0.5, 0.5), "y": rng.uniform(-0.3, 0.3), "yaw": rng.uniform(-3, 3)}
                    for o in scene.objects
                ]
                submit = seq == saves_each + 1
                path = "/api/participant/scenes/dining/" + ("submit" if submit else "draft")
                t0 = time.perf_counter()
                r = http.request("POST" if submit else "PUT", path, json={"seq": seq, "placements": poses}, headers=headers)
                mine.append(time.perf_counter() - t0)
                if r.status_code != 200:
                    errors.append(f"{r.status_code} {r.text[:100]}")
                    return
            with lock:
                latencies.extend(mine)
                acknowledged[f"b{i}"] = {p["object"]: (p["x"], p["y"], p["yaw"]) for p in poses}

    threads = [threading.Thread(target=participant, args=(i,)) for i in range(participants)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {"latencies": latencies, "acknowledged": acknowledged, "errors": errors, "wall": wall}


def lost_writes(base: str, key: str, acknowledged: dict) -> tuple[int, int]:
    data = httpx.get(f"{base}/api/studies/bench/export", headers={"Authorization": f"Bearer {key}"}, timeout=60).json()
    stored = {p["external_id"]: p for p in data["participants"]}
    lost = 0
    for ext, poses in acknowledged.items():
        arrangement = stored[ext]["arrangements"][0]
        got = {p["object"]: (p["x"], p["y"], p["yaw"]) for p in arrangement["placements"]}
        lost += got != poses
    duplicates = len(data["participants"]) - len(stored)
    return lost, duplicates


def new_database(backend: str) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tempfile.mkdtemp()}/bench.db"

    name = f"tidysim_bench_{uuid.uuid4().hex[:8]}"
    with create_engine(POSTGRES_ADMIN, isolation_level="AUTOCOMMIT").connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}"))
    return POSTGRES_ADMIN.rsplit("/", 1)[0] + f"/{name}"


# One save, as the server stores it (server/crud.py save_arrangement): lock the arrangement row,
# replace its placements, raise its seq and revision. SQLite takes the lock with BEGIN IMMEDIATE.
RAW_LOCK = "SELECT seq, revision FROM arrangements WHERE id = ? FOR UPDATE"
RAW_DELETE = "DELETE FROM placements WHERE arrangement_id = ?"
RAW_INSERT = "INSERT INTO placements (arrangement_id, object_id, x, y, z, yaw, placed) VALUES (?, ?, ?, ?, ?, ?, ?)"
RAW_UPDATE = "UPDATE arrangements SET seq = ?, revision = ?, state = 'draft', updated_at = ? WHERE id = ?"


def raw_connection(url: str):
    """A plain driver connection (no SQLAlchemy) with the server's SQLite settings."""
    if url.startswith("sqlite"):
        conn = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None, timeout=30, check_same_thread=False)
        conn.execute("PRAGMA synchronous=NORMAL")
        conn.execute("PRAGMA foreign_keys=ON")
        return conn

    return psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://"))


def raw_save(cursor, sqlite: bool, arrangement: int, seq: int, rows: list[tuple]) -> tuple[int, int]:
    """One save's statements (server/crud.py save_arrangement's, without its checks), one transaction."""

    sql = (lambda q: q.replace(" FOR UPDATE", "")) if sqlite else (lambda q: q.replace("?", "%s"))
    cursor.execute("BEGIN IMMEDIATE" if sqlite else "BEGIN")
    _, revision = cursor.execute(sql(RAW_LOCK), (arrangement,)).fetchone()
    cursor.execute(sql(RAW_DELETE), (arrangement,))
    cursor.executemany(sql(RAW_INSERT), rows)
    cursor.execute(sql(RAW_UPDATE), (seq, revision + 1, datetime.datetime.now(datetime.timezone.utc), arrangement))
    cursor.execute("COMMIT")
    return seq, revision + 1


def arrangement_ids(url: str) -> list[int]:
    with raw_connection(url) as conn:
        return [row[0] for row in conn.execute("SELECT a.id FROM arrangements a JOIN participants p ON p.id = a.participant_id")]


def writes_per_second(writer, ids: list, latencies: list[float]) -> dict:
    """Run `writer(id)` for every id at once (each appends its write latencies) and time them all."""
    threads = [threading.Thread(target=writer, args=(i,)) for i in ids]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return {"throughput": len(latencies) / (time.perf_counter() - t0), "p50_ms": 1000 * statistics.median(latencies)}


def raw_sql_reference(url: str, participants: int, saves_each: int) -> dict:
    """The same rows as the HTTP run (the bench study's arrangements, 10 placements per save),
    written by `participants` threads with one driver connection each, one transaction per save."""
    sqlite = url.startswith("sqlite")
    objects = [o.id for o in get_scene("dining").objects]
    latencies: list[float] = []
    lock = threading.Lock()

    def writer(arrangement: int) -> None:
        rng = random.Random(arrangement)
        conn = raw_connection(url)
        if not sqlite:
            conn.autocommit = True  # transactions begun and committed by raw_save's statements
        cursor = conn.cursor()
        mine = []
        for seq in range(1000, 1000 + saves_each + 1):
            rows = [
                (arrangement, o, rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-3, 3), True) for o in objects
            ]
            t0 = time.perf_counter()
            raw_save(cursor, sqlite, arrangement, seq, rows)
            mine.append(time.perf_counter() - t0)
        conn.close()
        with lock:
            latencies.extend(mine)

    return writes_per_second(writer, arrangement_ids(url)[:participants], latencies)


# The fairer reference: the same HTTP stack (uvicorn with its defaults, one process, request work
# in anyio's worker threads, SQLite writers queued on one lock as server/db.py does) with a bare
# endpoint that parses the JSON body and runs raw_save: HTTP + the database, none of the checks.
BARE_SAVE_CODE = """
import json, sys, threading, contextlib, anyio, uvicorn
from benchmarks.bench_api import raw_connection, raw_save
url, sqlite, local = sys.argv[2], sys.argv[2].startswith("sqlite"), threading.local()
writer = threading.Lock() if sqlite else contextlib.nullcontext()
def save(arrangement, body):
    if not hasattr(local, "cursor"):
        conn = raw_connection(url)
        if not sqlite:
            conn.autocommit = True
        local.cursor = conn.cursor()
    rows = [(arrangement, p["object"], p["x"], p["y"], p.get("z", 0.0), p.get("yaw", 0.0), p.get("placed", True)) for p in body["placements"]]
    with writer:
        return raw_save(local.cursor, sqlite, arrangement, body["seq"], rows)
async def app(scope, receive, send):
    chunks, more = [], True
    while more:
        message = await receive()
        chunks.append(message.get("body", b""))
        more = message.get("more_body", False)
    seq, revision = await anyio.to_thread.run_sync(save, int(scope["path"].rsplit("/", 1)[1]), json.loads(b"".join(chunks)))
    answer = json.dumps({"seq": seq, "revision": revision, "applied": True, "state": "draft"}).encode()
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(answer)).encode())]})
    await send({"type": "http.response.body", "body": answer})
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning", lifespan="off")
"""


def bare_http_reference(url: str, participants: int, saves_each: int) -> dict:
    """The same saves from the same clients (threads with httpx) to BARE_SAVE_CODE's endpoint."""

    port, scene = free_port(), get_scene("dining")
    proc = subprocess.Popen(
        [sys.executable, "-c", BARE_SAVE_CODE, str(port), url], cwd=REPO_ROOT, env={**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    )
    latencies: list[float] = []
    lock = threading.Lock()

    def client(arrangement: int) -> None:
        rng, mine = random.Random(arrangement), []
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
            for seq in range(2000, 2000 + saves_each + 1):
                poses = [
                    {"object": o.id, "x": rng.uniform(-0.5, 0.5), "y": rng.uniform(-0.3, 0.3), "yaw": rng.uniform(-3, 3)}
                    for o in scene.objects
                ]
                t0 = time.perf_counter()
                http.put(f"/save/{arrangement}", json={"seq": seq, "placements": poses}).raise_for_status()
                mine.append(time.perf_counter() - t0)
        with lock:
            latencies.extend(mine)

    try:
        harness.wait_until(lambda: _listening(port), 60, "the bare save endpoint")
        return writes_per_second(client, arrangement_ids(url)[:participants], latencies)
    finally:
        proc.terminate()
        proc.wait(10)


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


def bench(backend: str, participants: int, saves_each: int, workers: int = 1) -> dict:
    url = new_database(backend)
    key = setup_study(url)
    server = ServerProcess(url, workers=workers).start()
    try:
        result = run_clients(server.url, participants, saves_each)
        lost, dups = lost_writes(server.url, key, result["acknowledged"])
    finally:
        server.stop()
    reference = raw_sql_reference(url, participants, saves_each)
    http_reference = bare_http_reference(url, participants, saves_each)
    lat = sorted(result["latencies"])
    return {
        "reference": reference["throughput"],
        "reference_p50_ms": reference["p50_ms"],
        "http_reference": http_reference["throughput"],
        "backend": backend,
        "workers": workers,
        "requests": len(lat),
        "throughput": len(lat) / result["wall"],
        "p50_ms": 1000 * statistics.median(lat),
        "p99_ms": 1000 * lat[int(0.99 * (len(lat) - 1))],
        "lost": lost,
        "duplicates": dups,
        "errors": len(result["errors"]),
    }


# --- saves while a rating round is created ---------------------------------------------------------


def prepare_rating_study(url: str, work: Path) -> None:
    """A simulated study with an active NeatNet (and its test split) to build rating rounds from."""

    dataset, _ = simulate_dataset("sim", ["dining", "office"], 24, seed=1)
    neatnet, split = fit_method(
        dataset, "NeatNet", ["dining", "office"], n_test=6, seed=0, epochs=20, work_dir=work / "nn", overrides={"lr": 0.02}
    )
    save_method(neatnet, work / "neatnet.pt")
    with session_scope(Settings(database_url=url, data_dir=work / "data")) as session:
        datasets.import_dataset(session, dataset)
        model_registry.register_version(
            session,
            crud.get_study(session, "sim"),
            work / "neatnet.pt",
            work / "data" / "models",
            activate=True,
            metrics={"test_participants": split.test_ids},
        )


def steady_clients(base: str, participants: int, pause: float, stop: threading.Event) -> list[tuple[float, float, int]]:
    """Participants autosaving at a participant's pace (a save, then `pause` s, like the debounced
    autosave during a drag) until `stop`: (time sent, latency, status) per save; a failed or timed
    out save is what the participant would see as "reconnecting"."""
    scene = get_scene("dining")
    samples: list[tuple[float, float, int]] = []
    lock = threading.Lock()

    def participant(i: int) -> None:
        rng = random.Random(i)
        with httpx.Client(base_url=base, timeout=30) as http:
            token = http.post("/api/studies/bench/enrol", json={"consent": True, "external_id": f"s{i}"}).json()["token"]
            headers = {"Authorization": f"Bearer {token}"}
            seq = 0
            while not stop.is_set():
                seq += 1
                poses = [
                    {"object": o.id, "x": rng.uniform(-0.5, 0.5), "y": rng.uniform(-0.3, 0.3), "yaw": 0.0} for o in scene.objects
                ]
                t0 = time.perf_counter()
                try:
                    status = http.put(
                        "/api/participant/scenes/dining/draft", json={"seq": seq, "placements": poses}, headers=headers
                    ).status_code
                except httpx.TransportError:
                    status = 0
                with lock:
                    samples.append((t0, time.perf_counter() - t0, status))
                stop.wait(pause)

    threads = [threading.Thread(target=participant, args=(i,)) for i in range(participants)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return samples


def saves_during(url: str, work: Path, job: list[str], participants: int, idle_seconds: float) -> dict:
    """Participants saving at a steady pace on one `tidysim serve` process: an idle window, then
    `job` (a researcher's command) in another process on the same database, then a second idle
    window; saves measured throughout. The idle windows on both sides of the job make the
    reference see the same drift of the shared machine's load as the job does."""

    server = ServerProcess(url).start()
    stop = threading.Event()
    samples: list = []
    clients = threading.Thread(target=lambda: samples.extend(steady_clients(server.url, participants, 0.3, stop)))
    try:
        clients.start()
        time.sleep(idle_seconds)  # the idle reference window (a benchmark's duration, not a wait for a condition)
        job_start = time.perf_counter()
        env = {**os.environ, "TIDYSIM_DATABASE_URL": url, "TIDYSIM_DATA_DIR": str(work / "data"), "PYTHONPATH": str(REPO_ROOT)}
        done = subprocess.run(job, env=env, cwd=REPO_ROOT, capture_output=True, text=True)
        job_end = time.perf_counter()
        time.sleep(idle_seconds)  # the second idle window
        stop.set()
        clients.join()
    finally:
        stop.set()
        server.stop()
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(job[2:])} failed: {done.stderr[-2000:]}")
    start = min(t for t, _, _ in samples)

    def window(*spans: tuple[float, float]) -> dict:
        inside = [(lat, status) for t, lat, status in samples if any(lo <= t < hi for lo, hi in spans)]
        lat = sorted(x for x, _ in inside)
        return {
            "saves": len(lat),
            "p50_ms": 1000 * statistics.median(lat),
            "p99_ms": 1000 * lat[int(0.99 * (len(lat) - 1))],
            "max_ms": 1000 * lat[-1],
            "failed": sum(status != 200 for _, status in inside),
        }

    idle = window((start + 1.0, job_start), (job_end, float("inf")))
    return {"job_s": job_end - job_start, "idle": idle, "during": window((job_start, job_end))}


def during_rating_round(backend: str, participants: int, idle_seconds: float) -> dict:
    url, work = new_database(backend), Path(tempfile.mkdtemp())
    setup_study(url)
    prepare_rating_study(url, work)
    job = [sys.executable, "-m", "server.cli", "ratings", "create", "--study", "sim", "--name", "r1"]
    return {"backend": backend, "job": "rating round", **saves_during(url, work, job, participants, idle_seconds)}


# The same import in one transaction (as `tidysim import` stored it before it staged imports in
# batches): the comparison row of --during-import.
ONE_TRANSACTION_IMPORT = """
import sys
from server import datasets
from server.db import session_scope
from sim_scenes.dataset import load
with session_scope() as session:
    datasets.import_dataset(session, load(sys.argv[1]), sys.argv[2])
"""


def during_import(backend: str, participants: int, idle_seconds: float, imported: int) -> list[dict]:
    """`tidysim import` of an `imported`-participant study (short transactions), then the same
    file in one transaction, each while participants save."""

    work = Path(tempfile.mkdtemp())
    dataset, _ = simulate_dataset("sim", ["abstract_1", "abstract_2", "dining", "office"], imported, seed=2)
    path = work / "sim.json"
    path.write_text(dump_json(dataset))
    jobs = {
        "import (batches)": [sys.executable, "-m", "server.cli", "import", str(path)],
        "import (one transaction)": [sys.executable, "-c", ONE_TRANSACTION_IMPORT, str(path), "sim"],
    }
    rows = []
    for name, job in jobs.items():  # each on a database of its own
        url = new_database(backend)
        setup_study(url)
        rows.append({"backend": backend, "job": name, **saves_during(url, work, job, participants, idle_seconds)})
    return rows


def main_during_job(args: argparse.Namespace) -> None:
    load_before = os.getloadavg()
    n = args.participants[0]
    if args.during_import:
        rows = [row for b in args.backends.split(",") for row in during_import(b, n, args.idle_seconds, args.imported)]
        flag, section = f"--during-import --imported {args.imported}", "Saves during an import"
        job = (
            f"`tidysim import` of a {args.imported}-participant simulated study (4 scenes; staged in transactions of "
            "`IMPORT_BATCH` participants, made visible in one statement), then the same file imported in one "
            "transaction (how `tidysim import` stored it before)"
        )
    else:
        rows = [during_rating_round(b, n, args.idle_seconds) for b in args.backends.split(",")]
        flag, section = "--during-rating-round", "Saves during a rating round"
        job = (
            "`tidysim ratings create` (24 simulated participants, NeatNet active, 6 test participants: every compared "
            "baseline fitted, all experiments; generated in a background process at the lowest priority, SCHED_IDLE, server/jobs.py)"
        )
    load = os.getloadavg()
    lines = [
        f"Command: `flock /tmp/bench.lock nice -n 0 .venv/bin/python benchmarks/bench_api.py {flag} --participants {n} "
        f"--backends {args.backends}` (load average before {load_before[0]:.2f}, after {load[0]:.2f} on 2 cores: the "
        "benchmark ran alone under the benchmark lock, other test runs outside it).",
        "",
        f"{n} participants autosave the dining scene at a participant's pace (a save, then 0.3 s) on one "
        f"`tidysim serve` process; after an idle window, a researcher job runs in another process on the same database: {job}. "
        "Idle is the windows before and after the job, of the same run (each job has its own server and idle windows). `failed`: saves "
        'answered other than 200 or not at all (what a participant would see as "reconnecting"). Goal: p99 during '
        "within 2x of idle, none failed.",
        "",
        "| database | job | job (s) | window | saves | p50 (ms) | p99 (ms) | max (ms) | failed | p99 during / idle |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = r["during"]["p99_ms"] / r["idle"]["p99_ms"]
        for name in ("idle", "during"):
            w = r[name]
            lines.append(
                f"| {r['backend']} | {r['job']} | {r['job_s']:.1f} | {name} | {w['saves']} | {w['p50_ms']:.1f} | "
                f"{w['p99_ms']:.1f} | {w['max_ms']:.0f} | {w['failed']} | {f'{ratio:.2f}x' if name == 'during' else ''} |"
            )
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_section(section, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--participants", type=int, nargs="+", default=[6, 20], help="concurrent clients (one run each)")
    parser.add_argument("--saves", type=int, default=200, help="autosaves per participant before the submit")
    parser.add_argument("--backends", default="sqlite,postgres")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="server processes (`tidysim serve --workers`)")
    parser.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    parser.add_argument("--during-rating-round", action="store_true", help="saves while `tidysim ratings create` runs")
    parser.add_argument("--during-import", action="store_true", help="saves while `tidysim import` runs")
    parser.add_argument("--imported", type=int, default=200, help="participants of the imported study (--during-import)")
    parser.add_argument("--idle-seconds", type=float, default=15.0, help="idle window before the researcher job")
    args = parser.parse_args()
    if args.during_rating_round or args.during_import:
        main_during_job(args)
        return
    rows = [(n, bench(b, n, args.saves, w)) for w in args.workers for n in args.participants for b in args.backends.split(",")]
    load = os.getloadavg()
    lines = [
        f"Command: `.venv/bin/python benchmarks/bench_api.py --participants {' '.join(map(str, args.participants))} "
        f"--saves {args.saves} --workers {' '.join(map(str, args.workers))}` (load average at the end {load[0]:.2f} / {load[1]:.2f})",
        "",
        f"N concurrent participants, each {args.saves} autosaves of the 10-object dining scene "
        "then a submit, back to back as fast as the server answers (`tidysim serve`: one process, or `--workers 2`; clients in another "
        "process on the same 2 cores; loopback). Target: >= 300 autosaves/s, p99 <= 50 ms, zero lost writes. "
        "With N clients always waiting, latency is N / throughput (Little's law), so the target needs a "
        "concurrency the throughput can serve within 50 ms.",
        "",
        "Reference (same run, same database): the same rows (lock the arrangement, replace its 10 "
        "placements, raise its seq) written with raw SQL through the driver (sqlite3 / psycopg) by as many "
        "threads, one connection and one transaction per save, no HTTP and no server: what the database "
        "sustains. Goal: our throughput >= 50 % of it at 20 clients. The fairer reference, `HTTP + raw SQL`: "
        "the same clients sending the same saves to a bare endpoint on the same stack (uvicorn, one process, "
        "anyio worker threads, SQLite writers queued on one lock as server/db.py does) that parses the JSON body "
        "and runs the same raw SQL: what HTTP and the database cost without any of the server's checks (token, "
        "seq bound, validation) or its framework.",
        "",
        "| database | server processes | clients | requests | throughput (req/s) | p50 (ms) | p99 (ms) | lost writes | duplicates | errors "
        "| raw SQL reference (saves/s) | reference p50 (ms) | share of reference | HTTP + raw SQL (saves/s) | share of it |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, r in rows:
        lines.append(
            f"| {r['backend']} | {r['workers']} | {n} | {r['requests']} | {r['throughput']:.0f} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | "
            f"{r['lost']} | {r['duplicates']} | {r['errors']} | {r['reference']:.0f} | {r['reference_p50_ms']:.1f} "
            f"| {100 * r['throughput'] / r['reference']:.0f} % | {r['http_reference']:.0f} "
            f"| {100 * r['throughput'] / r['http_reference']:.0f} % |"
        )
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_section("Study server", text)


if __name__ == "__main__":
    main()
