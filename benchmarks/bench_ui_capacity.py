"""Capacity of the 3D simulator: how many participants one viser process serves while the
move-to-saved p99 (a drag's last message -> the side panel's "✓ All changes saved") stays
within 2x of a single participant's, with CPU and memory per participant.

`tidysim serve --workers 2 [--ui-workers N]` runs as deployed, on a fresh database per server;
load generator processes (`--generators`, the participants shared out over them) play the
participants over viser's websocket protocol (benchmarks/viser_load.py):
each enrols through the landing page's routes, opens the 3D app with its hand-off ticket, places
every object, then drags a random object to a random spot every `--think` seconds (+-50 %). The
load generator and the server share this machine's 2 cores. CPU and memory are those of the
viser processes (the ones listening on the 3D app's port), sampled from /proc: CPU over the
moving window, memory as the resident set above the same processes' idle one.

    .venv/bin/python benchmarks/bench_ui_capacity.py --write          # 1, 50, 100, 200, 300; sqlite, postgres; 1 and 2 processes
    .venv/bin/python benchmarks/bench_ui_capacity.py --quick          # seconds: 1 and 3 participants, SQLite, one process

Split into shorter runs, each adding its levels to one file (every run measures its own single
participant), then write the section from all of them:

    .venv/bin/python benchmarks/bench_ui_capacity.py --backends sqlite --ui-workers 1 --runs /tmp/ui.json
    .venv/bin/python benchmarks/bench_ui_capacity.py --backends sqlite --ui-workers 2 --runs /tmp/ui.json
    .venv/bin/python benchmarks/bench_ui_capacity.py --runs /tmp/ui.json --report-only --write
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import viser_load
from benchmarks.bench_load import cpu_seconds, drop_database, fresh_database
from benchmarks.report import replace_section
from tests.kit.harness import ServeCommand, run_async, wait_until

STUDY, SCENE = "capacity", "abstract_1"
SECTION = "3D simulator capacity"
SURFACE = (1.2, 1.0)  # abstract_1's table (sim_scenes/abstract_1.yaml)
PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class Level:
    backend: str
    ui_workers: int
    participants: int
    moves: int
    failed: int
    p50_ms: float
    p99_ms: float
    cpu_percent: float  # of one core, all viser processes together, while moving
    mib_per_participant: float
    connect_s: float
    run: int = 0  # which run (of a --runs file) measured it: ratios are taken within one run


def process_tree(root: int) -> list[int]:
    pids, queue = [], [root]
    while queue:
        pid = queue.pop()
        pids.append(pid)
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except (FileNotFoundError, ProcessLookupError):  # the thread (or process) ended meanwhile
                children = []
            queue.extend(int(c) for c in children)
    return pids


def listening_pids(root: int, port: int) -> list[int]:
    """The processes of `root`'s tree holding a socket that listens on `port` (the viser ones)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port and fields[3] == "0A":  # LISTEN
                inodes.add(fields[9])
    found = []
    for pid in process_tree(root):
        links = fd_links(pid)
        if any(link == f"socket:[{inode}]" for inode in inodes for link in links):
            found.append(pid)
    return found


def fd_links(pid: int) -> set[str]:
    """What the process's open file descriptors point to (e.g. `socket:[inode]`); a descriptor
    closed while they are read is left out, not the whole process."""
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return set()
    links = set()
    for fd in fds:
        try:
            links.add(os.readlink(fd))
        except (FileNotFoundError, ProcessLookupError):
            pass
    return links


def resident_mib(pids: list[int]) -> float:
    return sum(int(Path(f"/proc/{pid}/statm").read_text().split()[1]) for pid in pids) * PAGE / 2**20


def start_server(database_url: str, folder: Path, ui_workers: int) -> tuple[ServeCommand, str]:
    extra = ["--ui-workers", str(ui_workers)] if ui_workers > 1 else []
    # Every simulated participant enrols from this one address: lift the per-address enrolment limit.
    server = ServeCommand(database_url, folder / "data", "--workers", "2", *extra, TIDYSIM_ENROL_RATE_PER_MINUTE="1000000")
    try:
        line = server.proc.stdout.readline()  # the banner's last line: a new database's first key
        assert "researcher key:" in line, f"no researcher key in the banner: {server.banner + [line]}"
        key = line.split()[2]
        wait_until(server.healthy, 180, "tidysim serve to answer /healthz")  # slow to start on a busy machine
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {key}"}, timeout=30) as http:
            answer = http.post(
                "/api/studies",
                json={
                    "name": STUDY,
                    "title": "Capacity",
                    "scenes": [SCENE],
                    "consent_text": "Load test.",
                    "instructions": "Arrange.",
                },
            )
            answer.raise_for_status()
    except BaseException:
        server.stop()
        raise
    return server, key


def play_level(urls: list[str], viser_pids: list[int], seconds: float, think: float, processes: int) -> dict:
    """Open every tab and place every object, then keep moving for `seconds`; CPU and memory of
    the viser processes over the moving window. The tabs are shared out over `processes` load
    generator processes (one plays them all in this process)."""
    window: dict[str, float] = {}

    def connected() -> None:
        window.update(cpu0=cpu_seconds(viser_pids), mib=resident_mib(viser_pids))

    def ended() -> None:
        window.update(cpu1=cpu_seconds(viser_pids), mib=max(window["mib"], resident_mib(viser_pids)))

    if processes > 1:
        played = viser_load.play_in_processes(urls, SURFACE, seconds, think, processes, connected, ended)
    else:
        played = run_async(viser_load.play(urls, SURFACE, seconds, think, connected))
        ended()
    return {
        "moves": played.moves,
        "connect_s": played.connect_seconds,
        "mib": window["mib"],
        "cpu_percent": 100 * (window["cpu1"] - window["cpu0"]) / (played.ended_at - played.connected_at),
    }


def run_config(backend: str, ui_workers: int, counts: list[int], seconds: float, think: float, processes: int) -> list[Level]:
    """One server, the levels in ascending order (each level's participants leave before the
    next one's arrive). Memory per participant is the resident set above the server's idle one:
    memory a smaller level freed is reused by the next, larger one."""
    levels = []
    with tempfile.TemporaryDirectory() as folder:
        url = fresh_database(backend, folder)
        server, _ = start_server(url, Path(folder), ui_workers)
        try:
            # The viser processes of --ui-workers start after the REST API answers.
            wait_until(
                lambda: len(listening_pids(server.proc.pid, server.ui_port)) == ui_workers,
                180,
                f"{ui_workers} viser processes listening on the 3D app's port",
                interval=0.5,
            )
            viser_pids = listening_pids(server.proc.pid, server.ui_port)
            idle_mib = resident_mib(viser_pids)
            for count in sorted(counts):
                with httpx.Client(base_url=server.url, timeout=60) as http:
                    urls = [viser_load.enrol(http, STUDY) for _ in range(count)]
                # One participant makes few moves in a window: give the reference three windows.
                played = play_level(urls, viser_pids, seconds * (3 if count == 1 else 1), think, min(processes, count))
                latencies = np.array(played["moves"].latencies) * 1000
                level = Level(
                    backend,
                    ui_workers,
                    count,
                    len(latencies),
                    played["moves"].failures,
                    float(np.percentile(latencies, 50)) if len(latencies) else float("nan"),
                    float(np.percentile(latencies, 99)) if len(latencies) else float("nan"),
                    played["cpu_percent"],
                    (played["mib"] - idle_mib) / count,
                    played["connect_s"],
                )
                print(table([level]).splitlines()[-1], flush=True)
                levels.append(level)
        finally:
            server.stop()
            drop_database(url)
    return levels


def reference_of(level: Level, levels: list[Level]) -> Level:
    """The single participant of the same run and database (the ratio's denominator)."""
    return next((r for r in levels if r.run == level.run and r.backend == level.backend and r.participants == 1), level)


def table(levels: list[Level]) -> str:
    lines = [
        "| run | database | viser processes | participants | moves (failed) | move-to-saved p50 | p99 | "
        "p99 / one participant's | CPU, % of a core (per participant) | memory per participant | all connected after |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for level in levels:
        reference = reference_of(level, levels)
        lines.append(
            f"| {level.run} | {level.backend} | {level.ui_workers} | {level.participants} | {level.moves} ({level.failed}) | "
            f"{level.p50_ms:.0f} ms | {level.p99_ms:.0f} ms | {level.p99_ms / reference.p99_ms:.2f}x | "
            f"{level.cpu_percent:.0f} % ({level.cpu_percent / level.participants:.2f} %) | "
            f"{level.mib_per_participant:.2f} MiB | {level.connect_s:.1f} s |"
        )
    return "\n".join(lines)


def capacity(levels: list[Level], backend: str, ui_workers: int) -> int:
    """The most participants whose p99 stayed within 2x of their run's single participant's (and
    nothing failed)."""
    ok = [
        r.participants
        for r in levels
        if r.backend == backend
        and r.ui_workers == ui_workers
        and r.failed == 0
        and r.p99_ms <= 2 * reference_of(r, levels).p99_ms
    ]
    return max(ok, default=0)


def capacity_text(levels: list[Level], backend: str, ui_workers: int) -> str:
    """Per run of this setup: the most participants within 2x (or fewer than its smallest level)."""
    parts = []
    for run in sorted({r.run for r in levels if r.backend == backend and r.ui_workers == ui_workers}):
        mine = [r for r in levels if r.run == run and r.backend == backend and r.ui_workers == ui_workers]
        most = capacity(mine + [reference_of(mine[0], levels)], backend, ui_workers)
        smallest = min((r.participants for r in mine if r.participants > 1), default=0)
        parts.append(f"**{most}** (run {run})" if most > 1 else f"**fewer than {smallest}** (run {run})")
    return "participants within 2x of one participant's p99: " + ", ".join(parts)


@dataclass
class Run:
    """One invocation: its command, the load average before and after, its settings and levels."""

    command: str
    load: tuple[float, float]
    think: float
    seconds: float
    generators: int
    levels: list[Level]


def load_runs(path: Path) -> list[Run]:
    if not path.exists():
        return []
    return [
        Run(**{**run, "load": tuple(run["load"]), "levels": [Level(**level) for level in run["levels"]]})
        for run in json.loads(path.read_text())
    ]


def save_run(path: Path, run: Run) -> None:
    runs = load_runs(path)
    for level in run.levels:
        level.run = len(runs) + 1
    path.write_text(json.dumps([asdict(r) for r in [*runs, run]], indent=1))


def section_text(runs: list[Run]) -> str:
    """docs/benchmarks.md's section: how it was measured, the capacity per setup, the table."""
    levels = [level for run in runs for level in run.levels]
    setups = sorted({(r.backend, r.ui_workers) for r in levels}, key=lambda s: (s[0] != "sqlite", s[1]))
    summary = "\n".join(
        f"- {backend}, {n} viser process{'es' if n > 1 else ''}: {capacity_text(levels, backend, n)}" for backend, n in setups
    )
    commands = "\n".join(
        f"{i}. `flock /tmp/bench.lock nice -n 0 .venv/bin/python {run.command}`: load average "
        f"{run.load[0]:.1f} before, {run.load[1]:.1f} after (1 min)"
        for i, run in enumerate(runs, 1)
    )
    first = runs[0]
    return f"""Runs (each alone under the benchmark lock, but the machine's 2 cores were shared with other
people's test runs, a browser and trainings, whose load the averages include):

{commands}

The load generator ({first.generators} processes sharing out every participant's websocket) ran on the same 2
cores as the server: the figures are a lower bound of what a dedicated server does, and the ratio to the same
run's single participant is the measure.

Each participant drags a random object every {first.think:.0f} s (+-50 %) in {viser_load.DRAG_INTERVAL * 1000:.0f} ms
steps, as viser's client sends a mouse drag; move-to-saved runs from the drag's last message to the side panel's
"✓ All changes saved" (after the server showed the final pose) and includes the autosave's 0.3 s debounce.
`tidysim serve --workers 2 [--ui-workers N]` (the REST API in two processes), one server per database and
process count, levels in ascending order; CPU and memory are those of the viser processes only: CPU in % of one
core over the moving window ({first.seconds:.0f} s a level, three windows for the single participant), memory the
resident set above the same processes' idle one, per participant.

{summary}

{table(levels)}

{FINDINGS}
"""


FINDINGS = """The single participant's p99 is the slowest of about 20 moves, so the ratios move with it
(330-540 ms in these runs). What limited capacity, found with py-spy (`--gil`) on the viser process and the
load generator at 50-200 participants, and what changed:

- **The viser process, not the load generator.** The generator used 5-15 % of a core at 50-100 participants
  (and a third of that went into a camera rotation worked out twice per drag message, now once per camera
  pose); it now runs in `--generators` processes anyway, so that no one Python process decodes every
  participant's frames.
- **viser's thread pool.** Every drag update (about 20 a second while a participant drags) was a callback
  on viser's 32-thread pool: a hand-over per update, and, as viser documents, out of order. At 50
  participants 22 of the 32 threads were waiting on their tab's editor lock behind earlier updates of
  the same drag, so a drag's last update, the one that is saved, queued behind the ones before it. Pose
  streams (drags and gizmo turns) are now async callbacks applied on viser's event loop in arrival order
  (`server/ui/editor.py` `PoseInbox`; while a click holds the editor's lock they wait, collapsed into
  each object's newest pose, for one pool thread).
- **A wake-up per update.** Every update notified the tab's autosaver thread (11 % of the process's
  GIL-held samples); only a scene's first unsaved change does now.
- **The overlap test** of every pair was the largest part of an update in our code: it is now a few
  numpy calls on all pairs (2.5x faster at 9 objects) and follows a stream at most every 0.1 s (its last
  message always refreshes the outlines).

With the profiler's own harness (one generator process, 50 participants, SQLite, one viser process, load
average 7-10) move-to-saved went from p50 1286-1478 ms / p99 4063-6485 ms (two runs) to p50 327 ms / p99
563 ms. The earlier table of this section (load 5-21) had 7.5x at 50 and 21.7x at 100 participants.

**On the quiet machine (load 0.8-3, runs 8-10) the goal is met on both databases:** one viser process kept
200 participants at 1.46x (SQLite) and 1.62x (PostgreSQL) of one participant's p99, using 56-63 % of a core
(0.3 % and 0.7 MiB per participant), and two processes on PostgreSQL 200 at 1.61x; 300 on one SQLite process
were 2.48x (p50 341 ms, 73 % of a core).

The other users' load decides the rest. At load 10-19 (runs 1-4) 200 participants were 3.2x (SQLite) and
4.9x (PostgreSQL) on one process, and two viser processes (`--ui-workers 2`) did no better: together they
used the same 40-50 % of a core as one, which is what the load left, so the per-process GIL was not the
limit. At load 7-9 (runs 5 and 6) one SQLite process kept 200 participants within 2x (1.77x, p50 341 ms,
61 % of a core), and two processes kept 100 at 1.09x and 200 at 2.60x of that run's single participant
(328 ms, the lowest reference of all runs; 2.1x of run 5's). PostgreSQL at load 4-6 (run 7) stayed over 2x
(2.50x at 100, 5.39x at 200, p50 476 ms): there a save's path through the REST API and PostgreSQL (191
saves/s at most on this machine, section "Study server") shares the 2 cores with the viser process and the
load generator, and its queue is the difference from SQLite. What is left per update is viser's own work
on its event loop (decoding each message, two tasks per message, the pose setter's checks, a compressed
window per tab per update) and, per save, the REST call through httpx (about an eighth of the process's
GIL-held samples at 200 participants).
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--participants", default="1,50,100,200,300")
    parser.add_argument("--backends", default="sqlite,postgres")
    parser.add_argument("--ui-workers", default="1,2", help="viser process counts to measure")
    parser.add_argument("--seconds", type=float, default=30.0, help="moving window per level")
    parser.add_argument("--think", type=float, default=2.0, help="mean pause between two drags (s)")
    parser.add_argument("--generators", type=int, default=2, help="load generator processes the participants are shared out over")
    parser.add_argument("--quick", action="store_true", help="1 and 3 participants, SQLite, one process, 3 s")
    parser.add_argument(
        "--runs",
        type=Path,
        help="add this run to a JSON file of runs (to split the levels into several runs of a few minutes each)",
    )
    parser.add_argument("--report-only", action="store_true", help="measure nothing: the section from --runs")
    parser.add_argument(
        "--write", action="store_true", help="replace the section of docs/benchmarks.md (with every run of --runs, if given)"
    )
    args = parser.parse_args()
    if args.quick:
        args.participants, args.backends, args.ui_workers, args.seconds, args.think = "1,3", "sqlite", "1", 3.0, 1.0
    runs = load_runs(args.runs) if args.runs else []
    if not args.report_only:
        run = measure(args)
        if args.runs:
            save_run(args.runs, run)
            runs = load_runs(args.runs)
        else:
            runs = [run]
    section = section_text(runs)
    print(section)
    if args.write:
        replace_section(SECTION, section)


def measure(args: argparse.Namespace) -> Run:
    load_before = os.getloadavg()
    levels = []
    counts = [int(c) for c in args.participants.split(",")]
    for backend in args.backends.split(","):
        for i, ui_workers in enumerate(map(int, args.ui_workers.split(","))):
            # The reference (one participant) is measured once per database, on its first server.
            levels += run_config(
                backend, ui_workers, [c for c in counts if c > 1 or i == 0], args.seconds, args.think, args.generators
            )
    load_after = os.getloadavg()
    return Run(
        " ".join(["benchmarks/bench_ui_capacity.py", *sys.argv[1:]]),
        (load_before[0], load_after[0]),
        args.think,
        args.seconds,
        args.generators,
        levels,
    )


if __name__ == "__main__":
    main()
