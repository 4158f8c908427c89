"""`POST /predict` latency over loopback with NeatNet active.

A simulated study (dining + office), NeatNet fitted briefly (latency does not depend on how well it
is trained) and registered as the active model; the server runs as `tidysim serve` does (uvicorn,
one process) in a child process. Each request is what a robot would send: 2 example scenes (a
participant's dining and office arrangements, inline) and the office's 10 objects by name and
size. N client threads keep 20 requests in flight. Prints a Markdown table; --write replaces the
'## Prediction service' section of docs/benchmarks.md.

    .venv/bin/python benchmarks/bench_predict.py --write
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section  # noqa: E402
from tests.reliability.harness import ServerProcess  # noqa: E402

SCENES = ["dining", "office"]
COMMAND = ".venv/bin/python benchmarks/bench_predict.py --write"


def prepare(work: Path, participants: int, epochs: int) -> tuple[str, str, dict]:
    """Database with the study and an active NeatNet; returns (database url, researcher key, body)."""
    from model.methods.base import save_method
    from server import crud, datasets, model_registry
    from server.config import Settings
    from server.db import ensure_schema, session_scope
    from server.model_commands import fit_method
    from sim_scenes.catalog import get_scene
    from sim_scenes.simulated import simulate_dataset

    url = f"sqlite:///{work / 'bench.db'}"
    settings = Settings(database_url=url, data_dir=work / "data", auto_upgrade=True)
    ensure_schema(settings)
    dataset, _ = simulate_dataset("bench", SCENES, participants, seed=0)
    method, split = fit_method(dataset, "NeatNet", SCENES, n_test=4, seed=0, epochs=epochs, work_dir=work / "fit",
                               overrides={"lr": 0.02})  # fmt: skip
    save_method(method, work / "neatnet.pt")
    with session_scope(settings) as session:
        datasets.import_dataset(session, dataset)
        study = crud.get_study(session, "bench")
        model_registry.register_version(session, study, work / "neatnet.pt", settings.data_dir / "models", activate=True)
        key = crud.create_api_key(session, "bench")
    user = next(p for p in dataset.participants if p.id == split.test_ids[0])
    examples = [{"scene": a.scene, "placements": [p.model_dump() for p in a.placements]} for a in user.arrangements]
    office = get_scene("office")
    objects = [{"name": o.name, "size": list(o.size)} for o in office.objects if not o.held_out]
    assert len(examples) == 2 and len(objects) == 10
    body = {"study": "bench", "examples": examples,
            "target": {"objects": objects, "surface": [office.surface.width, office.surface.depth]}}  # fmt: skip
    return url, key, body


def drive(base: str, key: str, body: dict, in_flight: int, requests: int) -> tuple[list[float], float, int]:
    """`in_flight` threads each send back-to-back requests until `requests` are done; returns the
    latencies (s), the wall time and the number of failed requests."""
    latencies: list[float] = []
    failures = [0]
    lock = threading.Lock()
    remaining = [requests]

    def worker() -> None:
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=30) as http:
            while True:
                with lock:
                    if remaining[0] <= 0:
                        return
                    remaining[0] -= 1
                t0 = time.perf_counter()
                r = http.post("/predict", json=body)
                elapsed = time.perf_counter() - t0
                with lock:
                    if r.status_code == 200 and len(r.json()["poses"]) == 10:
                        latencies.append(elapsed)
                    else:
                        failures[0] += 1

    threads = [threading.Thread(target=worker) for _ in range(in_flight)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return latencies, time.perf_counter() - start, failures[0]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def in_process_costs(url: str, data_dir: Path, body: dict, repeats: int = 30) -> dict[str, float]:
    """Where a request's server time goes, measured in this process (seconds per request)."""
    from server.config import Settings
    from server.db import session_factory
    from server.model_registry import LoadedModels
    from server.predict import prepare
    from server.schemas import PredictIn

    sessions = session_factory(Settings(database_url=url, data_dir=data_dir))
    loaded = LoadedModels()
    request = PredictIn.model_validate(body)
    with sessions() as session:
        prepared = prepare(session, loaded, request)

    def timed(call, n: int) -> float:  # noqa: ANN001
        call()
        start = time.perf_counter()
        for _ in range(repeats):
            call()
        return (time.perf_counter() - start) / repeats / n

    def prepare_once() -> None:
        with sessions() as session:
            prepare(session, loaded, PredictIn.model_validate(body))

    one = [(prepared.examples, prepared.target)]
    return {
        "validation + database + checks (prepare)": timed(prepare_once, 1),
        "NeatNet, batch of 1": timed(lambda: prepared.method.predict_many(one), 1),
        "NeatNet, batch of 20 (per request)": timed(lambda: prepared.method.predict_many(one * 20), 20),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=2000)
    parser.add_argument("--in-flight", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--participants", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        url, key, body = prepare(work, args.participants, args.epochs)
        costs = in_process_costs(url, work / "data", body)
        server = ServerProcess(url, TIDYSIM_DATA_DIR=str(work / "data")).start()
        base = server.url
        try:
            drive(base, key, body, 4, 200)  # warm-up: model loaded, connections and caches warm
            rows = []
            for in_flight in args.in_flight:
                cpu_before = cpu_seconds(server.proc.pid)
                latencies, wall, failed = drive(base, key, body, in_flight, args.requests)
                cpu = (cpu_seconds(server.proc.pid) - cpu_before) / max(len(latencies), 1)
                rows.append((in_flight, len(latencies), failed, percentile(latencies, 50), percentile(latencies, 99),
                             statistics.fmean(latencies), len(latencies) / wall, cpu))  # fmt: skip
        finally:
            server.stop()
    load_after = os.getloadavg()[0]
    table = ["| requests in flight | requests | failed | p50 | p99 | mean | throughput | server CPU per request |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for in_flight, n, failed, p50, p99, mean, rps, cpu in rows:
        table.append(f"| {in_flight} | {n} | {failed} | {1000 * p50:.1f} ms | {1000 * p99:.1f} ms | {1000 * mean:.1f} ms "
                     f"| {rps:.0f} req/s | {1000 * cpu:.2f} ms |")  # fmt: skip
    text = "\n".join(table)
    text += "\n\nServer time per request, measured in-process: " + "; ".join(
        f"{name} {1000 * seconds:.2f} ms" for name, seconds in costs.items()
    ) + ". The rest of the server CPU per request is HTTP parsing, routing, the researcher-key check and JSON."
    body_md = (
        f"Command: `{COMMAND}` (simulated study, {args.participants} participants; NeatNet, dining + office, "
        f"active; each request: 2 inline example scenes and the office's 10 objects by name and size; "
        f"uvicorn in one process on loopback, SQLite; target p50 <= 10 ms, p99 <= 30 ms at 20 in flight).\n\n"
        f"{text}\n\nLoad average (1 min) before / after: {load_before:.2f} / {load_after:.2f} "
        f"(the machine is shared; figures are worse under load)."
    )
    at20 = [r for r in rows if r[0] == 20]
    if at20:
        met = at20[0][3] <= 0.010 and at20[0][4] <= 0.030
        body_md += f"\n\nTarget at 20 in flight (p50 <= 10 ms, p99 <= 30 ms): **{'met' if met else 'not met'}** in this run."
    print(body_md)
    if args.write:
        replace_section("Prediction service", body_md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
