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
example scenes' objects are. `--examples observed`: each request is what a robot sends on seeing a
half-tidied table - no examples, an inline target (the office's surface and 10 objects by name and
size) of which 5 carry x, y (a participant's office arrangement, the participants' in turn, the two
halves of the objects in turn, every observed object moved by a distinct sub-millimetre amount):
5 poses to answer, nothing reusable between requests. `--old-tree PATH` (a git worktree of an
earlier commit) measures that code too, in the same run: its own study database and NeatNet,
fitted by its own code in a process of its own, its server started from that tree with the same
interpreter (PYTHONPATH and the working directory at the tree), driven with the same request
bodies. Prints Markdown tables; --write rewrites the '## Prediction service' section of
docs/benchmarks.md: the parts this run measured (examples sent with each request: `same` /
`distinct`; a new observation every request: `observed`), the other parts kept as they were.

    .venv/bin/python benchmarks/bench_predict.py --examples same distinct --write
    git worktree add /tmp/old-tidysim 22a0d22
    .venv/bin/python benchmarks/bench_predict.py --examples observed --workers 2 --in-flight 20 --old-tree /tmp/old-tidysim --write
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import datetime
import importlib.util
import json
import os
import platform
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

# A child process preparing an earlier tree's study (`--child`) imports that tree (PYTHONPATH first).
if "BENCH_SOURCE_TREE" not in os.environ:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import BENCHMARKS_MD, replace_section

# This tree's modules, or in a `--child` an earlier tree's (PYTHONPATH): only what 22a0d22 has too.
import server
from model.methods.base import save_method
from model.neatnet import NeatNetConfig
from server import crud, datasets, model_registry, predict
from server.config import REPO_ROOT, Settings
from server.db import ensure_schema, session_factory, session_scope
from server.model_commands import fit_method
from server.model_registry import LoadedModels
from server.schemas import PredictIn
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import simulate_dataset

if "BENCH_SOURCE_TREE" in os.environ:  # the test kit of this script's own tree: an earlier tree may have none
    _spec = importlib.util.spec_from_file_location("harness", Path(__file__).resolve().parents[1] / "tests/kit/harness.py")
    harness = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(harness)
else:
    from tests.kit import harness
ServerProcess, free_port = harness.ServerProcess, harness.free_port

# On the shared machine a server has taken more than the harness's 60 s to start (load 20+).
_wait_until = harness.wait_until
harness.wait_until = lambda condition, timeout, what, interval=0.05: _wait_until(condition, max(timeout, 600), what, interval)

SCENES = ["dining", "office"]
EXAMPLES = {
    "same": "the same examples every request",
    "distinct": "a different user's examples every request",
    "observed": "a new observation every request",
}
OBSERVED_PART = "A new observation every request"  # the section's part for --examples observed
EXAMPLES_PART = "Examples sent with each request"  # ... for same / distinct
COMMAND = " ".join([".venv/bin/python benchmarks/bench_predict.py", *sys.argv[1:]])  # as run, named in the section


def prepare(work: Path, participants: int, epochs: int, observed: bool = False) -> tuple[str, str, dict, list[list[dict]]]:
    """Database with the study and an active NeatNet (`observed`: with the observed-object context,
    where the tree's NeatNet has it); returns (database url, researcher key, body, every
    participant's examples). Only APIs that 22a0d22 has too (`--old-tree` runs this there)."""

    url = f"sqlite:///{work / 'bench.db'}"
    settings = Settings(database_url=url, data_dir=work / "data", auto_upgrade=True)
    ensure_schema(settings)
    dataset, _ = simulate_dataset("bench", SCENES, participants, seed=0)
    overrides: dict = {"lr": 0.02}
    if observed and "observed_input" in {f.name for f in dataclasses.fields(NeatNetConfig)}:
        overrides["observed_input"] = True  # a robot's model (docs/model.md "What the robot sees")
    method, split = fit_method(
        dataset, "NeatNet", SCENES, n_test=4, seed=0, epochs=epochs, work_dir=work / "fit", overrides=overrides
    )
    save_method(method, work / "neatnet.pt")
    with session_scope(settings) as session:
        datasets.import_dataset(session, dataset)
        study = crud.get_study(session, "bench")
        model_registry.register_version(session, study, work / "neatnet.pt", settings.data_dir / "models", activate=True)
        key = crud.create_api_key(session, "bench")
    users = [
        [{"scene": a.scene, "placements": [p.model_dump() for p in a.placements]} for a in user.arrangements]
        for user in dataset.participants
    ]
    examples = users[[p.id for p in dataset.participants].index(split.test_ids[0])]
    office = get_scene("office")
    objects = [{"id": o.id, "name": o.name, "size": list(o.size)} for o in office.objects if not o.held_out]
    assert len(examples) == 2 and len(objects) == 10
    body = {
        "study": "bench",
        "examples": examples,
        "target": {"objects": objects, "surface": [office.surface.width, office.surface.depth]},
    }
    return url, key, body, users


def observed_body(body: dict, users: list[list[dict]], k: int) -> dict:
    """The k-th request of `--examples observed`: no examples; the target's objects by name and
    size, half of them (even or odd positions, in turn) at the k-th participant's office poses,
    moved towards the centre by k micrometres (x: k mod 1000, y: k div 1000)."""
    office = next(a for a in users[k % len(users)] if a["scene"] == "office")
    poses = {p["object"]: p for p in office["placements"] if p["placed"]}
    objects = []
    for i, o in enumerate(body["target"]["objects"]):
        item = {"name": o["name"], "size": o["size"]}
        if i % 2 == (k // len(users)) % 2 and o["id"] in poses:
            x, y = poses[o["id"]]["x"], poses[o["id"]]["y"]
            item.update(
                x=x + 1e-6 * (k % 1000) * (1 if x < 0 else -1),
                y=y + 1e-6 * (k // 1000) * (1 if y < 0 else -1),
                yaw=poses[o["id"]]["yaw"],
            )
        objects.append(item)
    return {"study": body["study"], "target": {**body["target"], "objects": objects}}


def expected_poses(body: dict) -> int:
    """How many poses the answer to `body` carries: one per target object not observed."""
    return sum("x" not in o for o in body["target"]["objects"])


class Bodies:
    """Request bodies: the same one every time, or (`distinct`) each a different user's examples -
    the participants' in turn, the first placement moved by a distinct sub-millimetre amount, so
    that no two bodies of a run carry the same examples - or (`observed`) each a new observation
    of a half-tidied table (`observed_body`)."""

    def __init__(self, body: dict, users: list[list[dict]], mode: str) -> None:
        self.users, self.mode, self.sent = users, mode, 0
        self.distinct = mode != "same"  # no answer of a run reusable by another request
        target = {**body["target"], "objects": [{"name": o["name"], "size": o["size"]} for o in body["target"]["objects"]]}
        self.base = body
        self.body = observed_body(body, users, 10**6) if mode == "observed" else {**body, "target": target}

    def take(self, n: int) -> list[dict]:
        if self.mode == "same":
            return [self.body] * n
        if self.mode == "observed":
            out = [observed_body(self.base, self.users, k) for k in range(self.sent, self.sent + n)]
            self.sent += n
            return out
        out = []
        for k in range(self.sent, self.sent + n):
            examples = json.loads(json.dumps(self.users[k % len(self.users)]))
            placement = next(p for p in examples[0]["placements"] if p["placed"])
            placement["x"] += 1e-6 * (k % 1000) * (1 if placement["x"] < 0 else -1)  # towards the centre: stays on the surface
            placement["y"] += 1e-6 * (k // 1000) * (1 if placement["y"] < 0 else -1)
            out.append({**self.body, "examples": examples})
        self.sent += n
        return out


async def _drive(port: int, requests: list[tuple[bytes, int]], in_flight: int) -> tuple[list[float], float, int]:
    latencies: list[float] = []
    failures = 0
    remaining = len(requests)

    async def connection() -> None:
        nonlocal remaining, failures
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            while remaining > 0:
                remaining -= 1
                request, poses = requests[remaining]
                start = time.perf_counter()
                writer.write(request)
                head = await reader.readuntil(b"\r\n\r\n")
                length = int(re.search(rb"(?im)^content-length:\s*(\d+)", head).group(1))
                body = await reader.readexactly(length)
                elapsed = time.perf_counter() - start
                if head.startswith(b"HTTP/1.1 200") and len(json.loads(body)["poses"]) == poses:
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

    def request(body: dict) -> tuple[bytes, int]:
        if id(body) not in encoded:
            payload = json.dumps(body).encode()
            encoded[id(body)] = (
                f"POST /predict HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {key}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(payload)}\r\n\r\n"
            ).encode() + payload
        return encoded[id(body)], expected_poses(body)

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

    sessions = session_factory(Settings(database_url=url, data_dir=data_dir))
    loaded = LoadedModels()
    body = bodies.body
    with sessions() as session:
        pool = [predict.prepare(session, loaded, PredictIn.model_validate(b)) for b in bodies.take(21 * (repeats + 1))]
    method = pool[0].method

    def timed(call, n: int) -> float:
        call()
        start = time.perf_counter()
        for _ in range(repeats):
            call()
        return (time.perf_counter() - start) / repeats / n

    def prepare_once() -> None:
        with sessions() as session:
            predict.prepare(session, loaded, PredictIn.model_validate(body))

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

    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    procs = [
        subprocess.Popen([sys.executable, "-c", BARE_CODE, str(port), str(answer)], env=env, cwd=REPO_ROOT)
        for _ in range(workers)
    ]
    try:
        harness.wait_until(lambda: _answers(port), 60, "the bare endpoint")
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
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


def measure(
    url: str,
    data_dir: Path,
    key: str,
    bodies: Bodies,
    workers: int,
    in_flights: list[int],
    requests: int,
    root: Path | None = None,
) -> list[tuple]:
    """Rows (workers, in flight, answered, failed, p50, p99, mean, throughput, server CPU per
    request, load average before / after the row, bare endpoint p50, p99, throughput) of the
    server run from the source tree `root` (default: this one)."""

    server = ServerProcess(url, workers=workers, root=root or REPO_ROOT, TIDYSIM_DATA_DIR=str(data_dir))
    # the modules the server will import, found as it finds them (its environment and directory)
    imported = subprocess.run(
        [sys.executable, "-c", "import server; print(server.__file__)"],
        env=server.env,
        cwd=server.root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(imported).resolve().is_relative_to(server.root.resolve()):
        raise RuntimeError(f"the server of {server.root} would import {imported}")
    server.start()
    rows = []
    try:
        answer = data_dir / "answer.json"  # a real answer's bytes, for the bare reference endpoint
        answer.write_bytes(
            httpx.post(f"{server.url}/predict", json=bodies.body, headers={"Authorization": f"Bearer {key}"}, timeout=120).content
        )
        # Warm-up: every worker has loaded the model once no request of a round is slow any more.
        for _ in range(20):
            warm, _, _ = drive(server.port, key, bodies, 4 * workers, 100 * workers)
            if warm and max(warm) < (0.5 if bodies.distinct else 0.1):  # every request fits a user: no round is that fast
                break
        for in_flight in in_flights:
            load = os.getloadavg()[0]
            cpu_before = process_tree_cpu_seconds(server.proc.pid)
            latencies, wall, failed = drive(server.port, key, bodies, in_flight, requests)
            cpu = (process_tree_cpu_seconds(server.proc.pid) - cpu_before) / max(len(latencies), 1)
            rows.append(
                (
                    workers,
                    in_flight,
                    len(latencies),
                    failed,
                    percentile(latencies, 50),
                    percentile(latencies, 99),
                    statistics.fmean(latencies),
                    len(latencies) / wall,
                    cpu,
                    load,
                    os.getloadavg()[0],
                )
            )
    finally:
        server.stop()
    bare = measure_bare(data_dir / "answer.json", key, bodies, workers, in_flights, requests)
    return [(*row, *bare[row[1]]) for row in rows]


def tree_label(root: Path) -> str:
    """The tree's commit, and how many files of model/ and server/ differ from it."""

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout.strip()

    changed = len(git("status", "--porcelain", "--", "model", "server").splitlines())
    return git("rev-parse", "--short", "HEAD") + (f" + {changed} uncommitted files of model/, server/" if changed else "")


def prepare_in_tree(
    root: Path, work: Path, args: argparse.Namespace, body: dict, users: list[list[dict]]
) -> tuple[str, str, dict]:
    """The study database and NeatNet of the source tree `root`, made by that tree's own code in a
    process of its own (`--child`): a model fitted by one tree's code need not load in another's.
    Returns (database url, researcher key, in-process costs per mode for these request bodies)."""

    work.mkdir(parents=True)
    (work / "bodies.json").write_text(json.dumps({"body": body, "users": users}))
    env = {**os.environ, "PYTHONPATH": str(root), "BENCH_SOURCE_TREE": str(root)}
    options = ["--participants", str(args.participants), "--epochs", str(args.epochs), "--examples", *args.examples]
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(work), *options], env=env, cwd=root, check=True)
    out = json.loads((work / "child.json").read_text())
    return out["url"], out["key"], out["costs"]


def child(work: Path, args: argparse.Namespace) -> None:
    """`--child`: prepare() and in_process_costs() with the modules of the tree on PYTHONPATH,
    for the parent's request bodies; the answer in work/child.json."""

    if not Path(server.__file__).resolve().is_relative_to(Path(os.environ["BENCH_SOURCE_TREE"]).resolve()):
        raise SystemExit(f"--child imported {server.__file__}, not the tree in BENCH_SOURCE_TREE")
    url, key, _, _ = prepare(work, args.participants, args.epochs, "observed" in args.examples)
    sent = json.loads((work / "bodies.json").read_text())
    costs = {mode: in_process_costs(url, work / "data", Bodies(sent["body"], sent["users"], mode)) for mode in args.examples}
    (work / "child.json").write_text(json.dumps({"url": url, "key": key, "costs": costs, "server": server.__file__}))


def stamp() -> str:
    """As benchmarks/report.py stamps a section: each part of this section carries its own."""

    return f"_Measured {datetime.date.today().isoformat()} on {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}._"


def existing_parts(path: Path) -> dict[str, str]:
    """The parts (### title -> text, its stamp first) of the '## Prediction service' section now
    in `path` (docs/benchmarks.md); a section of one run without parts is the examples part."""
    match = re.search(r"^## Prediction service\n(.*?)(?=^## |\Z)", path.read_text(), re.S | re.M) if path.exists() else None
    if match is None:
        return {}
    head, *rest = re.split(r"^### (.+)\n", match.group(1), flags=re.M)
    parts = {title: text.strip() for title, text in zip(rest[::2], rest[1::2])}
    if not parts and head.strip():
        parts[EXAMPLES_PART] = head.strip()
    return parts


def examples_part(args: argparse.Namespace, rows: list[tuple], costs: dict, load_before: float, load_after: float) -> str:
    """The `same` / `distinct` part: the table and text as this bench has always written them."""
    table = [
        "| examples | server processes | requests in flight | requests | failed | p50 | p99 | mean | throughput | server CPU per request "
        "| bare endpoint p50 / p99 | bare endpoint throughput | share of bare | bare + NeatNet (req/s) | share of bare + NeatNet |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, mode, workers, in_flight, n, failed, p50, p99, mean, rps, cpu, _, _, bare_p50, bare_p99, bare_rps in rows:
        # The fairer reference: the bare endpoint's time plus NeatNet's own (in-process, same run,
        # the batch /predict forms at this many in flight), spread over the server processes.
        network = (
            costs[label, mode]["NeatNet, batch of 1"]
            if in_flight == 1
            else costs[label, mode]["NeatNet, batch of 20 (per request)"]
        )
        with_network = 1 / (1 / bare_rps + network / workers)
        name = EXAMPLES[mode] + (f" ({label})" if args.old_tree else "")
        table.append(
            f"| {name} | {workers} | {in_flight} | {n} | {failed} | {1000 * p50:.1f} ms | {1000 * p99:.1f} ms "
            f"| {1000 * mean:.1f} ms | {rps:.0f} req/s | {1000 * cpu:.2f} ms "
            f"| {1000 * bare_p50:.1f} / {1000 * bare_p99:.1f} ms | {bare_rps:.0f} req/s | {100 * rps / bare_rps:.0f} % "
            f"| {with_network:.0f} | {100 * rps / with_network:.0f} % |"
        )
    text = "\n".join(table)
    text += (
        "\n\nServer time per request, measured in-process: "
        + "; ".join(
            f"{EXAMPLES[mode]}{f' ({label})' if args.old_tree else ''}: "
            + ", ".join(f"{name} {1000 * seconds:.2f} ms" for name, seconds in per_mode.items())
            for (label, mode), per_mode in costs.items()
            if mode != "observed"
        )
        + (
            ". The rest of the server CPU per request is HTTP parsing, routing, body parsing and JSON. "
            "Reference (same run): a bare ASGI endpoint on the same stack (uvicorn with the same defaults, one SO_REUSEPORT "
            "socket per process) that reads each request and answers with the bytes of a real /predict answer, driven by "
            "the same client; goal: /predict >= 50 % of its throughput at 20 in flight. The bare endpoint runs no model, so "
            "its throughput is out of reach of any server that does; the fairer reference, `bare + NeatNet`, adds "
            "NeatNet's own time per request (in-process, same run, the batch that many requests in flight form) to the "
            "bare endpoint's: what the server costs besides the network and HTTP."
        )
    )
    body_md = (
        f"Command: `{COMMAND}` (simulated study, {args.participants} participants; NeatNet, dining + office, "
        f"active; each request: 2 inline example scenes and the office's 10 objects by name and size; "
        f"uvicorn on loopback (`tidysim serve`, and `tidysim serve --workers 2`), SQLite; {args.requests} requests "
        f"per row after a warm-up; target p50 <= 10 ms, p99 <= 30 ms at 20 in flight).\n\n"
        f"{text}\n\nLoad average (1 min) before / after: {load_before:.2f} / {load_after:.2f} "
        f"(the machine is shared; figures are worse under load)."
    )
    for label, mode, workers, in_flight, _, _, p50, p99, *_ in rows:
        if in_flight == 20:
            met = p50 <= 0.010 and p99 <= 0.030
            body_md += (
                f"\n\nTarget at 20 in flight with {workers} server process{'es' if workers > 1 else ''}, "
                f"{EXAMPLES[mode]}{f' ({label})' if args.old_tree else ''}: "
                f"**{'met' if met else 'not met'}** in this run."
            )
    return body_md


def observed_part(args: argparse.Namespace, rows: list[tuple], costs: dict, load_before: float, load_after: float) -> str:
    """The `observed` part: each source tree's rows side by side, the same request bodies."""
    table = [
        "| server code | server processes | requests in flight | requests | failed | p50 | p99 | mean | throughput "
        "| server CPU per request | NeatNet in-process, batch of 20 (per request) / batch of 1 | bare endpoint p50 / p99 "
        "| bare endpoint throughput | load average (1 min) during the row |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, _, workers, in_flight, n, failed, p50, p99, mean, rps, cpu, load0, load1, bare_p50, bare_p99, bare_rps in rows:
        cost = costs[label, "observed"]
        table.append(
            f"| {label} | {workers} | {in_flight} | {n} | {failed} | {1000 * p50:.1f} ms | {1000 * p99:.1f} ms "
            f"| {1000 * mean:.1f} ms | {rps:.0f} req/s | {1000 * cpu:.2f} ms "
            f"| {1000 * cost['NeatNet, batch of 20 (per request)']:.2f} / {1000 * cost['NeatNet, batch of 1']:.2f} ms "
            f"| {1000 * bare_p50:.1f} / {1000 * bare_p99:.1f} ms | {bare_rps:.0f} req/s | {load0:.2f} -> {load1:.2f} |"
        )
    body_md = (
        f"Command: `{COMMAND}` (simulated study, {args.participants} participants; NeatNet, dining + office, active, "
        f"{args.epochs} epochs, each tree's model fitted by that tree's code; each request: no examples, an inline target "
        f"of the office's surface and 10 objects by name and size, 5 of them observed at a participant's office poses "
        f"(the participants and the two halves in turn, each request's observed poses moved by a distinct "
        f"sub-millimetre amount): 5 poses answered; the same request bodies for every tree; uvicorn on loopback, SQLite; "
        f"{args.requests} requests per row after a warm-up; goal p50 <= 15 ms, p99 <= 40 ms at 20 in flight with "
        f"`--workers 2`). Rows in the order measured.\n\n"
        + "\n".join(table)
        + "\n\nServer code: the commit of the tree the server ran from (`--old-tree`: a git worktree, run with the same "
        "interpreter, PYTHONPATH and working directory at the tree; checked before each start that the server imports that "
        "tree's modules). NeatNet in-process: `predict_many` on fresh "
        "requests of the same kind, in the bench's own process, with that tree's code. Bare endpoint: the reference "
        "of the section's first part (no model, the bytes of a real answer), measured right after each server.\n\n"
        "Server time per request, measured in-process: "
        + "; ".join(
            f"{label}: " + ", ".join(f"{name} {1000 * seconds:.2f} ms" for name, seconds in per_mode.items())
            for (label, mode), per_mode in costs.items()
            if mode == "observed"
        )
        + ".\n\n"
        f"Load average (1 min) before / after the run: {load_before:.2f} / {load_after:.2f} (2 cores, shared with "
        "other work; figures are worse under load)."
    )
    for label, workers in dict.fromkeys((row[0], row[2]) for row in rows if row[3] == 20):
        met = [row[6] <= 0.015 and row[7] <= 0.040 for row in rows if row[3] == 20 and (row[0], row[2]) == (label, workers)]
        body_md += (
            f"\n\nGoal at 20 in flight with {workers} server process{'es' if workers > 1 else ''}, {label}: "
            f"**{'met' if all(met) else 'not met'}** in this run ({sum(met)} of {len(met)} rows)."
        )
    return body_md


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=10000)
    parser.add_argument("--in-flight", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="server processes to measure")
    parser.add_argument("--participants", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument(
        "--examples",
        nargs="+",
        choices=sorted(EXAMPLES),
        default=["same"],
        help="same: every request repeats one user's examples; distinct: a different user's each time; "
        "observed: no examples, a half-observed target, new every request",
    )
    parser.add_argument(
        "--old-tree", type=Path, help="also measure the server of this source tree (a git worktree of an earlier commit)"
    )
    parser.add_argument(
        "--rounds", type=int, default=1, help="with --old-tree: measure the trees this many times, in turn (ABBA...)"
    )
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)  # see child()
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    if "observed" in args.examples and len(args.examples) > 1:  # its model has the context, theirs not
        parser.error("--examples observed is measured in a run of its own")
    if args.child:
        child(args.child, args)
        return 0

    load_before = os.getloadavg()[0]
    rows, costs = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "this").mkdir()
        url, key, body, users = prepare(work / "this", args.participants, args.epochs, "observed" in args.examples)
        trees = [(tree_label(REPO_ROOT) + " (this tree)", None, url, key)]
        for mode in args.examples:
            costs[trees[0][0], mode] = in_process_costs(url, work / "this" / "data", Bodies(body, users, mode))
        if args.old_tree:
            old_url, old_key, old_costs = prepare_in_tree(args.old_tree.resolve(), work / "old", args, body, users)
            label = tree_label(args.old_tree)
            trees.append((label, args.old_tree.resolve(), old_url, old_key))
            costs.update({(label, mode): cost for mode, cost in old_costs.items()})
        for turn, mode in ((turn, mode) for turn in range(args.rounds) for mode in args.examples):
            for label, root, tree_url, tree_key in trees[:: -1 if turn % 2 else 1]:
                data_dir = work / ("old" if root else "this") / "data"
                rows += [
                    (label, mode, *row)
                    for workers in args.workers
                    for row in measure(
                        tree_url, data_dir, tree_key, Bodies(body, users, mode), workers, args.in_flight, args.requests, root
                    )
                ]
    load_after = os.getloadavg()[0]
    parts = {}
    if any(mode != "observed" for mode in args.examples):
        parts[EXAMPLES_PART] = examples_part(args, [r for r in rows if r[1] != "observed"], costs, load_before, load_after)
    if "observed" in args.examples:
        parts[OBSERVED_PART] = observed_part(args, [r for r in rows if r[1] == "observed"], costs, load_before, load_after)
    for title, text in parts.items():
        print(f"### {title}\n\n{text}\n")
    if args.write:
        write_parts(parts)
    return 0


def write_parts(parts: dict[str, str]) -> None:
    """Rewrite the '## Prediction service' section: these parts stamped today, the others as they were."""

    kept = {**existing_parts(BENCHMARKS_MD), **{title: f"{stamp()}\n\n{text}" for title, text in parts.items()}}
    replace_section(
        "Prediction service",
        "Each part below comes from a run of its own: its date and command are in it.\n\n"
        + "\n\n".join(f"### {title}\n\n{kept[title]}" for title in (EXAMPLES_PART, OBSERVED_PART) if title in kept),
        BENCHMARKS_MD,
    )


if __name__ == "__main__":
    sys.exit(main())
