"""Server CPU per autosave of two versions of the code, in the same run: the same clients (20
threads, 30 saves each, as bench_api.py) against `tidysim serve` started from each tree. CPU
seconds of the server process (from /proc) per request, enrolment included, hold up far better
than throughput on a shared machine.

    git worktree add /tmp/before <commit>
    .venv/bin/python benchmarks/bench_save_cpu.py /tmp/before .
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.bench_api import new_database, run_clients, setup_study
from tests.kit.harness import SERVER_CODE, free_port


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(tree: str, backend: str, clients: int, saves: int) -> tuple[float, float, int]:
    """(server CPU ms per request, saves/s, errors) of the server started from `tree`."""
    url = new_database(backend)
    setup_study(url)
    port = free_port()
    env = {
        **os.environ,
        "TIDYSIM_DATABASE_URL": url,
        "TIDYSIM_AUTO_UPGRADE": "false",
        "TIDYSIM_ENROL_RATE_PER_MINUTE": "1000000",
        "PYTHONPATH": str(Path(tree).resolve()),
    }
    proc = subprocess.Popen([sys.executable, "-c", SERVER_CODE, str(port), "1"], env=env, cwd=tree)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(1200):  # up to 10 minutes: a server on a heavily shared machine starts slowly
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.5)
        before = cpu_seconds(proc.pid)
        result = run_clients(base, clients, saves)
        used = cpu_seconds(proc.pid) - before
    finally:
        proc.terminate()
        proc.wait(20)
    requests = len(result["latencies"]) + clients  # the saves and submits, and each client's enrolment
    return 1000 * used / requests, len(result["latencies"]) / result["wall"], len(result["errors"])


def main() -> None:
    trees = sys.argv[1:] or ["."]
    print(f"load average before {os.getloadavg()[0]:.2f}")
    for backend in ("sqlite", "postgres"):
        for tree in trees:
            ms, rps, errors = measure(tree, backend, 20, 30)
            print(f"| {backend} | {tree} | {ms:.2f} ms | {rps:.0f} saves/s | {errors} errors |", flush=True)
    print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
