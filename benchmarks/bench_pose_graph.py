"""Pose-Graph: fit time and solve time (sampling & scoring, population 1000) on the office scene
of a 75-participant simulated study (67 training users), next to a per-candidate Python loop of
the same scoring step (what the vectorised numpy version replaces).

    .venv/bin/python benchmarks/bench_pose_graph.py            # print
    .venv/bin/python benchmarks/bench_pose_graph.py --write    # also docs/benchmarks.md "Pose-Graph"
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import replace_section
from model.experiments.run import split_study
from model.methods.pose_graph import learn_pose_graph
from sim_scenes.simulated import simulate_dataset

SCENES = ["abstract_1", "abstract_2", "dining", "office"]


def naive_score_step(graph, positions: np.ndarray, placed: list[int], child: int) -> np.ndarray:
    """The scoring step with a Python loop over candidates (for comparison only)."""
    out = np.zeros(len(positions))
    for c in range(len(positions)):
        out[c] = sum(graph.edge_log_likelihood(positions[c : c + 1], other, child)[0] for other in placed)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    load_before = "%.2f / %.2f / %.2f" % os.getloadavg()
    dataset, _ = simulate_dataset("bench", SCENES, 75, seed=0)
    study = split_study(dataset, n_test=8, seed=0)
    train = study.training(["office"])
    arrangements = [u.arrangements["office"] for u in train.users]
    objects = [o for o in study.scenes["office"].object_ids if o != "laptop"]

    start = time.perf_counter()
    graph = learn_pose_graph(arrangements, objects)
    fit_s = time.perf_counter() - start

    rows = []
    for population in (100, 1000, 10000):
        times = []
        for r in range(args.repeats):
            start = time.perf_counter()
            _, stats = graph.solve(population=population, seed=r)
            times.append(time.perf_counter() - start)
        rows.append((population, statistics.median(times), stats))

    # one scoring step (last object against all others), vectorised vs looped, population 1000
    positions = np.tile(graph.mean_positions, (1000, 1, 1)) + np.random.default_rng(0).normal(0, 0.02, (1000, len(objects), 2))
    placed, child = list(range(len(objects) - 1)), len(objects) - 1
    start = time.perf_counter()
    vectorised = sum(graph.edge_log_likelihood(positions, other, child) for other in placed)
    vec_s = time.perf_counter() - start
    start = time.perf_counter()
    looped = naive_score_step(graph, positions, placed, child)
    loop_s = time.perf_counter() - start
    assert np.allclose(vectorised, looped)

    n_edges = len(graph.edges)
    components = [len(m.weights) for m in graph.edges.values()]
    body = [
        "Command: `.venv/bin/python benchmarks/bench_pose_graph.py --write` (simulated study, 75 participants, "
        "seed 0, split 67/8; office scene without the held-out laptop: "
        f"{len(objects)} objects, {n_edges} edges, {len(arrangements)} training arrangements).",
        f"Load average (1/5/15 min) before: {load_before}; after: "
        + "%.2f / %.2f / %.2f" % os.getloadavg()
        + " (2 cores shared with other work).",
        "",
        f"- Fit (EM per pair, 1-3 components by BIC, scikit-learn, one BLAS thread): **{fit_s:.2f} s** "
        "(edges with 1/2/3 components: " + "/".join(str(components.count(k)) for k in (1, 2, 3)) + ").",
        "",
        "| population | solve time (median of %d) | resamples | best cost |" % args.repeats,
        "|---|---|---|---|",
    ]
    for population, seconds, stats in rows:
        body.append(f"| {population} | {seconds * 1000:.1f} ms | {stats['resamples']} | {stats['best_cost']:.1f} |")
    body += [
        "",
        f"One scoring step (object {len(objects)} against the {len(placed)} placed, population 1000): "
        f"vectorised {vec_s * 1000:.2f} ms vs Python loop over candidates {loop_s * 1000:.0f} ms "
        f"(**{loop_s / vec_s:.0f}x**).",
        f"Tree root: {rows[1][2]['root']}; first tree edges: " + ", ".join(f"{p}->{c}" for p, c in rows[1][2]["tree"][:4]) + ".",
    ]
    text = "\n".join(body)
    print(text)
    if args.write:
        replace_section("Pose-Graph", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
