"""Autosave + submit throughput and latency over loopback, on SQLite and PostgreSQL.

Starts `tidysim serve`-equivalent uvicorn in a separate process (one worker, as deployed), drives it
from client threads that autosave a dining scene at full speed, then checks the export: every
acknowledged write present, nothing duplicated. Prints a Markdown table and, with --write,
replaces the '## Study server' section of docs/benchmarks.md.

    .venv/bin/python benchmarks/bench_api.py --write
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section  # noqa: E402
from tests.reliability.harness import ServerProcess  # noqa: E402
from sim_scenes.catalog import get_scene  # noqa: E402

POSTGRES_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def setup_study(database_url: str) -> str:
    from server import crud
    from server.config import Settings
    from server.db import ensure_schema, session_scope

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
                poses = [{"object": o.id, "x": rng.uniform(-0.5, 0.5), "y": rng.uniform(-0.3, 0.3), "yaw": rng.uniform(-3, 3)}
                         for o in scene.objects]  # fmt: skip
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


def bench(backend: str, participants: int, saves_each: int, workers: int = 1) -> dict:
    tmp = tempfile.mkdtemp()
    if backend == "sqlite":
        url = f"sqlite:///{tmp}/bench.db"
    else:
        from sqlalchemy import create_engine, text

        name = f"tidysim_bench_{uuid.uuid4().hex[:8]}"
        with create_engine(POSTGRES_ADMIN, isolation_level="AUTOCOMMIT").connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
        url = POSTGRES_ADMIN.rsplit("/", 1)[0] + f"/{name}"
    key = setup_study(url)
    server = ServerProcess(url, workers=workers).start()
    try:
        result = run_clients(server.url, participants, saves_each)
        lost, dups = lost_writes(server.url, key, result["acknowledged"])
    finally:
        server.stop()
    lat = sorted(result["latencies"])
    return {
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--participants", type=int, nargs="+", default=[6, 20], help="concurrent clients (one run each)")
    parser.add_argument("--saves", type=int, default=200, help="autosaves per participant before the submit")
    parser.add_argument("--backends", default="sqlite,postgres")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="server processes (`tidysim serve --workers`)")
    parser.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    args = parser.parse_args()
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
        "| database | server processes | clients | requests | throughput (req/s) | p50 (ms) | p99 (ms) | lost writes | duplicates | errors |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, r in rows:
        lines.append(
            f"| {r['backend']} | {r['workers']} | {n} | {r['requests']} | {r['throughput']:.0f} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | "
            f"{r['lost']} | {r['duplicates']} | {r['errors']} |"
        )
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_section("Study server", text)


if __name__ == "__main__":
    main()
