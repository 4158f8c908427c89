"""Many participants at once: latency and where the limit is, on SQLite and PostgreSQL.

The server runs as deployed (one uvicorn process, `tidysim serve`-like) on loopback; this
process plays N participants (asyncio, tests/kit/workload.py): each enrols, arranges two
scenes with a debounced autosave per drag (at most one save in flight, at most one per 0.3 s:
about 3 saves/s while dragging), submits each and finishes; arrivals are spread over 3 s. After
each run the tables are checked against what the clients were told (lost acknowledged writes,
duplicated participants or arrangements). CPU use of the server process, of the database
server (PostgreSQL backends) and of this client process is sampled from /proc, so the table
says what gives first.

    .venv/bin/python benchmarks/bench_load.py --write             # 50,100,200,400 participants
    .venv/bin/python benchmarks/bench_load.py --participants 200 --backends sqlite

--write replaces the '## Load' section of docs/benchmarks.md and the figures section of
docs/reliability.md.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section
from server import crud
from server.config import Settings
from server.db import engine_for, session_scope, upgrade
from tests.kit.harness import ServerProcess
from tests.kit.workload import (
    Workload,
    check_acknowledged_writes_present,
    new_logs,
    percentile,
    run_participants,
    stored_state,
)

ROOT = Path(__file__).resolve().parents[1]
POSTGRES_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
STUDY, SCENES = "load", ["abstract_1", "dining"]
RELIABILITY_MD = ROOT / "docs" / "reliability.md"
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        total += (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime
    return total


def postgres_pids() -> list[int]:
    out = subprocess.run(["pgrep", "-u", "postgres", "postgres"], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def fresh_database(backend: str, folder: str) -> str:
    if backend == "sqlite":
        return f"sqlite:///{folder}/load.db"

    name = f"tidysim_load_{uuid.uuid4().hex[:8]}"
    with create_engine(POSTGRES_ADMIN, isolation_level="AUTOCOMMIT").connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}"))
    return POSTGRES_ADMIN.rsplit("/", 1)[0] + f"/{name}"


def drop_database(url: str) -> None:
    if url.startswith("postgresql"):
        engine_for(url).dispose()
        with create_engine(POSTGRES_ADMIN, isolation_level="AUTOCOMMIT").connect() as conn:
            conn.execute(text(f"DROP DATABASE IF EXISTS {url.rsplit('/', 1)[1]} WITH (FORCE)"))


def prepare(url: str) -> None:
    upgrade(url)
    with session_scope(Settings(database_url=url)) as session:
        crud.ensure_study(session, STUDY, SCENES)


def run(backend: str, participants: int) -> dict:
    folder = tempfile.mkdtemp(prefix="tidysim-load-")
    url = fresh_database(backend, folder)
    try:
        prepare(url)
        server = ServerProcess(url).start()
        try:
            db_before = {pid: cpu_seconds([pid]) for pid in (postgres_pids() if backend == "postgres" else [])}
            cpu_before = (cpu_seconds([server.proc.pid]), time.process_time())
            workload = Workload(STUDY, SCENES, drags_per_scene=4, save_interval=0.3, retry_for=600)
            started = time.perf_counter()
            logs = asyncio.run(run_participants(server.url, workload, new_logs(participants), arrival_window=3.0))
            wall = time.perf_counter() - started
            # PostgreSQL backends started during the run count from zero
            db_cpu = (
                sum(cpu_seconds([pid]) - db_before.get(pid, 0.0) for pid in set(postgres_pids()) | set(db_before))
                if db_before
                else 0.0
            )
            cpu = (cpu_seconds([server.proc.pid]) - cpu_before[0], db_cpu, time.process_time() - cpu_before[1])
        finally:
            server.stop()
        stored = stored_state(url, STUDY)
    finally:
        drop_database(url)
    latencies = [t for log in logs for t in log.latencies]
    problems = check_acknowledged_writes_present(logs, stored)
    return {
        "backend": backend,
        "participants": participants,
        "saves": len(latencies),
        "wall": wall,
        "throughput": len(latencies) / wall,
        "p50": 1000 * percentile(latencies, 0.5),
        "p99": 1000 * percentile(latencies, 0.99),
        "lost": len(problems),
        "duplicates": sum(e["participants"] - 1 for e in stored.values()),
        "errors": sum(len(log.refusals) for log in logs) + sum(log.retries for log in logs),
        "finished": sum(log.finished for log in logs),
        "server_cpu": cpu[0] / wall,
        "db_cpu": cpu[1] / wall,
        "client_cpu": cpu[2] / wall,
        # CPU the server process spent per save (enrol and finish included): what one dedicated
        # core could sustain does not depend on how busy the shared machine was
        "cpu_ms_per_save": 1000 * cpu[0] / max(1, len(latencies)),
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| database | participants | saves | saves/s | p50 (ms) | p99 (ms) | lost | duplicates | errors | "
        "server CPU | server CPU per save (ms) | PostgreSQL CPU | clients CPU |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        db_cpu = f"{100 * r['db_cpu']:.0f} %" if r["backend"] == "postgres" else "-"
        lines.append(
            f"| {r['backend']} | {r['participants']} | {r['saves']} | {r['throughput']:.0f} | {r['p50']:.0f} | "
            f"{r['p99']:.0f} | {r['lost']} | {r['duplicates']} | {r['errors']} | {100 * r['server_cpu']:.0f} % | "
            f"{r['cpu_ms_per_save']:.1f} | "
            f"{db_cpu} | {100 * r['client_cpu']:.0f} % |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--participants", default="50,100,200,400", help="comma-separated counts")
    parser.add_argument("--backends", default="sqlite,postgres")
    parser.add_argument("--write", action="store_true", help="update docs/benchmarks.md and docs/reliability.md")
    args = parser.parse_args()
    load_before = os.getloadavg()
    rows = []
    for backend in args.backends.split(","):
        for count in (int(c) for c in args.participants.split(",")):
            rows.append(run(backend, count))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    load_after = os.getloadavg()
    text = "\n".join(
        [
            f"Command: `.venv/bin/python benchmarks/bench_load.py --participants {args.participants}`",
            "",
            "Each participant enrols, makes 4 drags per scene on 2 scenes (a debounced autosave each, at most one "
            "in flight and one per 0.3 s), submits both and finishes: 10 saves + enrol + finish. One uvicorn "
            "process; the participants are asyncio clients in another process; loopback. `lost`: acknowledged "
            "saves not found in the tables (or not exactly as sent); `errors`: refusals and retried requests. "
            "CPU: share of one core, averaged over the run (PostgreSQL: every backend of the shared server, so "
            "other users' queries too).",
            f"Machine load (1-min average) before / after: {load_before[0]:.1f} / {load_after[0]:.1f} "
            "(2 cores shared with other work).",
            "",
            table(rows),
        ]
    )
    print(text)
    if args.write:
        replace_section("Load: participants at once", text)
        if RELIABILITY_MD.exists():
            replace_section("Load figures", text, path=RELIABILITY_MD)


if __name__ == "__main__":
    main()
