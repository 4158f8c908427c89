"""Total `tidysim evaluate` time on two 75-participant studies in the same run: the paper's four
scenes (simulated, `simulate_dataset`) and a researcher's own four authored scenes with a
population from the independent generator of tests/kit/own_study.py. 67 / 8 split, all four
experiments on every scene, Pose-Graph population 1000; broken down by phase from each run's own
`timings_s`, once with the baselines only and once with NeatNet at a short epoch count. NeatNet's
cost is linear in epochs (one network per scene set and masking: 10 for the paper's scenes, 9 for
the authored ones, whose new-scene experiment trains one network on all four), so the paper's
2000 epochs are extrapolated from the measured seconds per epoch.

    .venv/bin/python benchmarks/bench_evaluate.py                 # print
    .venv/bin/python benchmarks/bench_evaluate.py --write         # also docs/benchmarks.md "Evaluation"
    .venv/bin/python benchmarks/bench_evaluate.py --epochs 50     # NeatNet epochs for the timed run
    .venv/bin/python benchmarks/bench_evaluate.py --write --network --full results/sim75/seed1/results.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section
from model.experiments.run import split_study
from model.methods import get_method
from server.cli import main as tidysim
from sim_scenes.dataset import save
from sim_scenes.simulated import save_truth, simulate_dataset
from tests.kit.own_study import write_study

SCENES = ["abstract_1", "abstract_2", "dining", "office"]
PAPER_EPOCHS = 2000


def load_average() -> str:
    return "%.2f / %.2f / %.2f" % os.getloadavg()


def timed_run(data: Path, out: Path, extra: list[str]) -> tuple[float, dict[str, float], str]:
    args = ["evaluate", "--data", str(data), "--seed", "0", "--out", str(out), *extra]
    start = time.perf_counter()
    status = tidysim(args)
    seconds = time.perf_counter() - start
    if status != 0:
        raise SystemExit(f"tidysim {' '.join(args)} exited {status}")
    result = json.loads((out / "results.json").read_text())
    return seconds, result["timings_s"], "tidysim " + " ".join(args[:1] + args[1:5] + extra)


def grouped(timings: dict[str, float]) -> dict[str, float]:
    """Phase totals: NeatNet training, each baseline's fitting, predicting, everything else."""
    groups: dict[str, float] = {}
    for key, seconds in timings.items():
        if key.startswith("experiment "):
            continue
        kind, _, rest = key.partition(" ")
        name = rest.split(" [")[0]
        label = "NeatNet training" if kind == "fit" and name == "NeatNet" else f"{kind} {name}"
        groups[label] = groups.get(label, 0.0) + seconds
    return dict(sorted(groups.items(), key=lambda kv: -kv[1]))


def one_network() -> str:
    dataset, _ = simulate_dataset("bench75", SCENES, 75, seed=0)
    train = split_study(dataset, 8, 0).training(["dining"])
    method = get_method("NeatNet")  # the paper's preset: 2000 epochs
    load = load_average()
    start = time.perf_counter()
    method.fit(train)
    seconds = time.perf_counter() - start
    return (
        f"One paper-settings NeatNet training (known-scene dining, 67 users, {PAPER_EPOCHS} epochs, one thread): "
        f"**{seconds:.0f} s** ({seconds / PAPER_EPOCHS * 1000:.1f} ms per epoch; load before {load})."
    )


def full_run(path: Path) -> list[str]:
    """A finished paper-settings run, from its own results.json (measured when it ran)."""
    result = json.loads(path.read_text())
    groups = grouped(result["timings_s"])
    lines = [
        f"Paper settings, measured by the run itself: `{result['command']}` (epochs: {result['epochs']}, "
        f"started {result['started_at']}): **{result['wall_time_s'] / 60:.1f} min** wall time "
        f"(run beside other evaluations on the shared machine).",
        "",
        "| phase | seconds |",
        "|---|---|",
    ]
    lines += [f"| {label} | {seconds:.1f} |" for label, seconds in groups.items() if seconds >= 0.5]
    return lines


def studies(folder: Path) -> dict[str, Path]:
    """The two 75-participant studies as dataset files (with their truth sidecars beside them)."""
    dataset, truth = simulate_dataset("bench75", SCENES, 75, seed=0)
    save(dataset, folder / "bench75.json")
    save_truth(truth, folder / "bench75.truth.json")
    return {
        "paper scenes (simulated)": folder / "bench75.json",
        "4 authored scenes (own generator)": write_study(folder / "own", n=75, seed=0),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--epochs", type=int, default=20, help="NeatNet epochs for the timed NeatNet run (default 20)")
    parser.add_argument(
        "--network",
        action="store_true",
        help="also time one whole paper-settings NeatNet training (known-scene dining, 2000 epochs) to check the extrapolation",
    )
    parser.add_argument(
        "--full",
        type=Path,
        help="results.json of a finished paper-settings run (2000 epochs) to "
        "report beside the timed runs, e.g. results/sim75/seed0/results.json",
    )
    args = parser.parse_args()

    rows, phases = [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        data = studies(folder)
        load_before = load_average()
        runs = {}
        for extra, tag in ((["--no-neatnet"], "baselines"), (["--epochs", str(args.epochs)], "neatnet")):
            for name, path in data.items():
                runs[name, tag] = timed_run(path, folder / f"{path.stem}-{tag}", extra)
        load_after = load_average()
    for name in data:
        base_s, _, base_cmd = runs[name, "baselines"]
        neat_s, neat_timings, neat_cmd = runs[name, "neatnet"]
        groups = grouped(neat_timings)
        training_s = groups.get("NeatNet training", 0.0)
        per_epoch = training_s / args.epochs
        paper_total = neat_s - training_s + per_epoch * PAPER_EPOCHS
        rows.append((name, base_s, neat_s, per_epoch, paper_total))
        phases += [
            "",
            f"{name}, the {args.epochs}-epoch run (`{neat_cmd}`; baselines only: `{base_cmd}`), from its "
            "results.json `timings_s`:",
            "",
            "| phase | seconds |",
            "|---|---|",
            *[f"| {label} | {seconds:.2f} |" for label, seconds in groups.items() if seconds >= 0.05],
            f"| other (split, data conversion, figures, report) | {neat_s - sum(groups.values()):.2f} |",
        ]
    paper, own = rows
    body = [
        "Command: `nice -n 10 .venv/bin/python benchmarks/bench_evaluate.py --write --epochs "
        + str(args.epochs)
        + (" --network" if args.network else "")
        + (f" --full {args.full}" if args.full else "")
        + "`: two "
        "75-participant studies in the same process, split 67/8 seed 0, all four experiments on every scene, "
        "Pose-Graph population 1000, CPU. The paper's scenes are `simulate_dataset(seed=0)`; the authored ones "
        "(kitchen counter, vanity shelf, bedside table, desk corner; 5-6 objects each) come from the independent "
        "generator in tests/kit/own_study.py.",
        f"Load average (1/5/15 min) before: {load_before}; after: {load_after} "
        "(2 cores shared with other work: figures are upper bounds, compare the ratio).",
        "",
        f"| study | baselines only | NeatNet at {args.epochs} epochs | ms per epoch, all networks | "
        f"extrapolated to {PAPER_EPOCHS} epochs |",
        "|---|---|---|---|---|",
        *[
            f"| {name} | {base:.1f} s | {neat:.1f} s | {epoch * 1000:.0f} | {total / 60:.1f} min |"
            for name, base, neat, epoch, total in rows
        ],
        f"| ratio authored / paper | {own[1] / paper[1]:.2f} | {own[2] / paper[2]:.2f} | {own[3] / paper[3]:.2f} | "
        f"{own[4] / paper[4]:.2f} |",
        "",
        "The first run in the process (paper scenes, baselines only) also loads GloVe and torch.",
        *phases,
    ]
    if args.network:
        body += ["", one_network()]
    if args.full is not None:
        body += ["", *full_run(args.full)]
    text = "\n".join(body)
    print(text)
    if args.write:
        replace_section("Evaluation", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
