"""`POST /predict` latency over loopback with NeatNet active.

A simulated study (dining + office), NeatNet fitted briefly (latency does not depend on how well it
is trained) and registered as the active model; the server runs as `tidysim serve` does (uvicorn,
one process, or `--workers N`) in a child process. Each request is what a robot would send: 2
example scenes (a participant's dining and office arrangements, inline) and the office's 10
objects by name and size. The client keeps N requests in flight on N keep-alive connections; it is
a small asyncio HTTP/1.1 client (the request bytes prepared before the clock starts, every answer
parsed and checked) so that it takes little of the 2 cores from the server it measures. Each
request checks the key, resolves the active model and runs NeatNet. `--examples same`: every request
repeats one user's examples (a robot serving one household: NeatNet's fit of that user is cached);
`--examples distinct`: each request carries a different user's examples (the participants' in turn,
each moved by a distinct sub-millimetre amount), so no fit is ever reused - only the decodes of the
example scenes' objects are. Prints a Markdown table; --write replaces the '## Prediction service'
section of docs/benchmarks.md.

    .venv/bin/python benchmarks/bench_predict.py --examples same distinct --write
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section
from tests.reliability import harness
from tests.reliability.harness import ServerProcess

# On the shared machine a server has taken more than the harness's 60 s to start (load 20+).
_wait_until = harness.wait_until
harness.wait_until = lambda condition, timeout, what, interval=0.05: _wait_until(condition, max(timeout, 600), what, interval)

SCENES = ["dining", "office"]
EXAMPLES = {"same": "the same examples every request", "distinct": "a different user's examples every request"}
COMMAND = " ".join([".venv/bin/python benchmarks/bench_predict.py", *sys.argv[1:]])  # as run, named in the section


def prepare(work: Path, participants: int, epochs: int) -> tuple[str, str, dict, list[list[dict]]]:
    """Database with the study and an active NeatNet; returns (database url, researcher key, body,
    every participant's examples)."""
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
    users = [[{"scene": a.scene, "placements": [p.model_dump() for p in a.placements]} for a in user.arrangements]
             for user in dataset.participants]  # fmt: skip
    examples = users[[p.id for p in dataset.participants].index(split.test_ids[0])]
    office = get_scene("office")
    objects = [{"name": o.name, "size": list(o.size)} for o in office.objects if not o.held_out]
    assert len(examples) == 2 and len(objects) == 10
    body = {"study": "bench", "examples": examples,
            "target": {"objects": objects, "surface": [office.surface.width, office.surface.depth]}}  # fmt: skip
    return url, key, body, users


class Bodies:
    """Request bodies: the same one every time, or (`distinct`) each a different user's examples -
    the participants' in turn, the first placement moved by a distinct sub-millimetre amount, so
    that no two bodies of a run carry the same examples."""

    def __init__(self, body: dict, users: list[list[dict]], distinct: bool) -> None:
        self.body, self.users, self.distinct, self.sent = body, users, distinct, 0

    def take(self, n: int) -> list[dict]:
        if not self.distinct:
            return [self.body] * n
        out = []
        for k in range(self.sent, self.sent + n):
            examples = json.loads(json.dumps(self.users[k % len(self.users)]))
            placement = next(p for p in examples[0]["placements"] if p["placed"])
            placement["x"] += 1e-6 * (k % 1000) * (1 if placement["x"] < 0 else -1)  # towards the centre: stays on the surface
            placement["y"] += 1e-6 * (k // 1000) * (1 if placement["y"] < 0 else -1)
            out.append({**self.body, "examples": examples})
        self.sent += n
        return out


async def _drive(port: int, requests: list[bytes], in_flight: int) -> tuple[list[float], float, int]:
    latencies: list[float] = []
    failures = 0
    remaining = len(requests)

    async def connection() -> None:
        nonlocal remaining, failures
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            while remaining > 0:
                remaining -= 1
                request = requests[remaining]
                start = time.perf_counter()
                writer.write(request)
                head = await reader.readuntil(b"\r\n\r\n")
                length = int(re.search(rb"(?im)^content-length:\s*(\d+)", head).group(1))
                body = await reader.readexactly(length)
                elapsed = time.perf_counter() - start
                if head.startswith(b"HTTP/1.1 200") and len(json.loads(body)["poses"]) == 10:
                    latencies.append(elapsed)
                else:
                    failures += 1
        finally:
            writer.close()

    start = time.perf_counter()
    await asyncio.gather(*(connection() for _ in range(in_flight)))
    return latencies, time.perf_counter() - start, failures


def drive(port: int, key: str, bodies: Bodies, in_flight: int, requests: int) -> tuple[list[float], float, int]:
    """`in_flight` connections each send back-to-back requests until `requests` are done; returns
    the latencies (s) of the correct answers, the wall time and the number of failed requests."""
    encoded: dict[int, bytes] = {}

    def request(body: dict) -> bytes:
        if id(body) not in encoded:
            payload = json.dumps(body).encode()
            encoded[id(body)] = (f"POST /predict HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {key}\r\n"
                                 f"Content-Type: application/json\r\nContent-Length: {len(payload)}\r\n\r\n").encode() + payload  # fmt: skip
        return encoded[id(body)]

    return asyncio.run(_drive(port, [request(body) for body in bodies.take(requests)], in_flight))


def process_tree_cpu_seconds(pid: int) -> float:
    """User + system CPU time so far of a process and its descendants (Linux /proc): uvicorn's
    workers are children of the process started."""
    total, todo = 0.0, [pid]
    while todo:
        current = todo.pop()
        try:
            fields = Path(f"/proc/{current}/stat").read_text().rsplit(")", 1)[1].split()
            children = Path(f"/proc/{current}/task/{current}/children").read_text().split()
        except FileNotFoundError:  # exited meanwhile
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        todo += [int(c) for c in children]
    return total


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def in_process_costs(url: str, data_dir: Path, bodies: Bodies, repeats: int = 30) -> dict[str, float]:
    """Where a request's server time goes, measured in this process (seconds per request); NeatNet
    on fresh bodies for every call (distinct bodies: no fit reused)."""
    from server.config import Settings
    from server.db import session_factory
    from server.model_registry import LoadedModels
    from server.predict import prepare
    from server.schemas import PredictIn

    sessions = session_factory(Settings(database_url=url, data_dir=data_dir))
    loaded = LoadedModels()
    body = bodies.body
    with sessions() as session:
        pool = [prepare(session, loaded, PredictIn.model_validate(b)) for b in bodies.take(21 * (repeats + 1))]
    method = pool[0].method

    def timed(call, n: int) -> float:
        call()
        start = time.perf_counter()
        for _ in range(repeats):
            call()
        return (time.perf_counter() - start) / repeats / n

    def prepare_once() -> None:
        with sessions() as session:
            prepare(session, loaded, PredictIn.model_validate(body))

    def neatnet(n: int):
        fresh = iter(pool)
        return lambda: method.predict_many([(p.examples, p.target) for p in (next(fresh) for _ in range(n))])

    return {
        "validation + database + checks (prepare)": timed(prepare_once, 1),
        "NeatNet, batch of 1": timed(neatnet(1), 1),
        "NeatNet, batch of 20 (per request)": timed(neatnet(20), 20),
    }


# The reference: a bare ASGI endpoint on the same server stack (uvicorn, its defaults, one
# SO_REUSEPORT socket per process as `tidysim serve --workers N`) that reads the request and
# answers with the bytes of a real /predict answer: what HTTP alone costs.
BARE_CODE = """
import sys, uvicorn
from server.workers import reuse_port_socket
answer = open(sys.argv[2], "rb").read()
headers = [(b"content-type", b"application/json"), (b"content-length", str(len(answer)).encode())]
async def app(scope, receive, send):
    more = True
    while more:
        more = (await receive()).get("more_body", False)
    await send({"type": "http.response.start", "status": 200, "headers": headers})
    await send({"type": "http.response.body", "body": answer})
config = uvicorn.Config(app, log_level="warning", lifespan="off")
uvicorn.Server(config).run(sockets=[reuse_port_socket("127.0.0.1", int(sys.argv[1]))])
"""


def measure_bare(answer: Path, key: str, bodies: Bodies, workers: int, in_flights: list[int], requests: int) -> dict[int, tuple]:
    """in flight -> (p50, p99, throughput) of the bare endpoint with `workers` processes."""
    import subprocess

    from server.config import REPO_ROOT
    from tests.reliability.harness import free_port, wait_until

    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    procs = [subprocess.Popen([sys.executable, "-c", BARE_CODE, str(port), str(answer)], env=env, cwd=REPO_ROOT)
             for _ in range(workers)]  # fmt: skip
    try:
        wait_until(lambda: _answers(port), 60, "the bare endpoint")
        drive(port, key, bodies, 4 * workers, 200 * workers)  # warm-up
        out = {}
        for in_flight in in_flights:
            latencies, wall, _ = drive(port, key, bodies, in_flight, requests)
            out[in_flight] = (percentile(latencies, 50), percentile(latencies, 99), len(latencies) / wall)
        return out
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(10)


def _answers(port: int) -> bool:
    import socket

    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


def measure(url: str, data_dir: Path, key: str, bodies: Bodies, workers: int, in_flights: list[int], requests: int) -> list[tuple]:
    import httpx

    server = ServerProcess(url, workers=workers, TIDYSIM_DATA_DIR=str(data_dir)).start()
    rows = []
    try:
        answer = data_dir / "answer.json"  # a real answer's bytes, for the bare reference endpoint
        answer.write_bytes(httpx.post(f"{server.url}/predict", json=bodies.body, headers={"Authorization": f"Bearer {key}"},
                                      timeout=120).content)  # fmt: skip
        # Warm-up: every worker has loaded the model once no request of a round is slow any more.
        for _ in range(20):
            warm, _, _ = drive(server.port, key, bodies, 4 * workers, 100 * workers)
            if warm and max(warm) < (0.5 if bodies.distinct else 0.1):  # every request fits a user: no round is that fast
                break
        for in_flight in in_flights:
            cpu_before = process_tree_cpu_seconds(server.proc.pid)
            latencies, wall, failed = drive(server.port, key, bodies, in_flight, requests)
            cpu = (process_tree_cpu_seconds(server.proc.pid) - cpu_before) / max(len(latencies), 1)
            rows.append((workers, in_flight, len(latencies), failed, percentile(latencies, 50), percentile(latencies, 99),
                         statistics.fmean(latencies), len(latencies) / wall, cpu))  # fmt: skip
    finally:
        server.stop()
    bare = measure_bare(data_dir / "answer.json", key, bodies, workers, in_flights, requests)
    return [(*row, *bare[row[1]]) for row in rows]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=10000)
    parser.add_argument("--in-flight", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="server processes to measure")
    parser.add_argument("--participants", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--examples", nargs="+", choices=sorted(EXAMPLES), default=["same"],
                        help="same: every request repeats one user's examples; distinct: a different user's each time")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    rows, costs = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        url, key, body, users = prepare(work, args.participants, args.epochs)
        for mode in args.examples:
            costs[mode] = in_process_costs(url, work / "data", Bodies(body, users, mode == "distinct"))
            bodies = Bodies(body, users, mode == "distinct")
            rows += [(mode, *row) for workers in args.workers
                     for row in measure(url, work / "data", key, bodies, workers, args.in_flight, args.requests)]  # fmt: skip
    load_after = os.getloadavg()[0]
    table = ["| examples | server processes | requests in flight | requests | failed | p50 | p99 | mean | throughput | server CPU per request "
             "| bare endpoint p50 / p99 | bare endpoint throughput | share of bare | bare + NeatNet (req/s) | share of bare + NeatNet |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for mode, workers, in_flight, n, failed, p50, p99, mean, rps, cpu, bare_p50, bare_p99, bare_rps in rows:
        # The fairer reference: the bare endpoint's time plus NeatNet's own (in-process, same run,
        # the batch /predict forms at this many in flight), spread over the server processes.
        network = costs[mode]["NeatNet, batch of 1"] if in_flight == 1 else costs[mode]["NeatNet, batch of 20 (per request)"]
        with_network = 1 / (1 / bare_rps + network / workers)
        table.append(f"| {EXAMPLES[mode]} | {workers} | {in_flight} | {n} | {failed} | {1000 * p50:.1f} ms | {1000 * p99:.1f} ms "
                     f"| {1000 * mean:.1f} ms | {rps:.0f} req/s | {1000 * cpu:.2f} ms "
                     f"| {1000 * bare_p50:.1f} / {1000 * bare_p99:.1f} ms | {bare_rps:.0f} req/s | {100 * rps / bare_rps:.0f} % "
                     f"| {with_network:.0f} | {100 * rps / with_network:.0f} % |")  # fmt: skip
    text = "\n".join(table)
    text += "\n\nServer time per request, measured in-process: " + "; ".join(
        f"{EXAMPLES[mode]}: " + ", ".join(f"{name} {1000 * seconds:.2f} ms" for name, seconds in per_mode.items())
        for mode, per_mode in costs.items()
    ) + (". The rest of the server CPU per request is HTTP parsing, routing, body parsing and JSON. "
         "Reference (same run): a bare ASGI endpoint on the same stack (uvicorn with the same defaults, one SO_REUSEPORT "
         "socket per process) that reads each request and answers with the bytes of a real /predict answer, driven by "
         "the same client; goal: /predict >= 50 % of its throughput at 20 in flight. The bare endpoint runs no model, so "
         "its throughput is out of reach of any server that does; the fairer reference, `bare + NeatNet`, adds "
         "NeatNet's own time per request (in-process, same run, the batch that many requests in flight form) to the "
         "bare endpoint's: what the server costs besides the network and HTTP.")
    body_md = (
        f"Command: `{COMMAND}` (simulated study, {args.participants} participants; NeatNet, dining + office, "
        f"active; each request: 2 inline example scenes and the office's 10 objects by name and size; "
        f"uvicorn on loopback (`tidysim serve`, and `tidysim serve --workers 2`), SQLite; {args.requests} requests "
        f"per row after a warm-up; target p50 <= 10 ms, p99 <= 30 ms at 20 in flight).\n\n"
        f"{text}\n\nLoad average (1 min) before / after: {load_before:.2f} / {load_after:.2f} "
        f"(the machine is shared; figures are worse under load)."
    )
    for mode, workers, in_flight, _, _, p50, p99, *_ in rows:
        if in_flight == 20:
            met = p50 <= 0.010 and p99 <= 0.030
            body_md += (f"\n\nTarget at 20 in flight with {workers} server process{'es' if workers > 1 else ''}, "
                        f"{EXAMPLES[mode]}: "
                        f"**{'met' if met else 'not met'}** in this run.")  # fmt: skip
    print(body_md)
    if args.write:
        replace_section("Prediction service", body_md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
