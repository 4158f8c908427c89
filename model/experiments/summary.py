"""Several `tidysim evaluate` runs (seeds) -> Markdown: our tables beside the paper's, and a check of
each finding of section 4.4. Used to write docs/results.md.

    .venv/bin/python -m model.experiments.summary results/sim75/seed*/results.json \
        --truth results/sim75/data/sim75.truth.json > results/sim75/summary.md

Our cells are the mean over seeds of each run's mean over test users (± sd over seeds). The paper's
Tables 1, 3 and 4 are human tidiness ratings (0-10) and Table 2 is position error (cm) against the
user's own arrangement: Table 2 compares like with like (our `error_cm`); for the others our
nearest equivalent is the error against the simulated ideal and its proxy rating, which is a fixed
transform of that error and NOT a human rating (sim_scenes.simulated.proxy_rating).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.experiments.data import GroundTruth

# The paper's Tables 1-4 (section 4.4). None: '---' in the paper.
PAPER: dict[str, dict[str, Any]] = {
    "known-scene": {
        "measure": "rating 0-10 (higher is better)",
        "columns": ["abstract_1", "abstract_2", "dining", "office", "Average"],
        "rows": {
            "Mean-Position": [3.25, 3.00, 2.34, 2.22, 2.70],
            "NeatNet-No-Prefs": [4.50, 3.75, 2.58, 3.70, 3.63],
            "Pose-Graph": [None, None, 6.98, 7.82, 7.40],
            "Positive-Example": [8.75, 7.50, 8.60, 9.18, 8.51],
            "NeatNet": [8.75, 8.25, 9.12, 8.90, 8.76],
        },
    },
    "new-object": {
        "measure": "error vs the user's own arrangement, cm (lower is better)",
        "columns": ["dining: cup", "dining: fork", "dining: knife", "dining: plate", "Average (paper's 4)"],
        "rows": {
            "Random-Position": [26.70, 15.76, 15.96, 7.10, 16.38],
            "NeatNet-No-Prefs": [13.20, 14.98, 13.38, 2.88, 11.12],
            "Mean-Position": [11.42, 15.06, 13.48, 1.64, 10.40],
            "NeatNet": [5.72, 1.18, 1.44, 1.96, 2.58],
        },
    },
    "unseen-object": {
        "measure": "rating 0-10 (higher is better)",
        "columns": ["abstract_1: big_blue_box", "office: laptop", "Average"],
        "rows": {
            "Mean-With-Offset": [2.58, 4.68, 3.63],
            "Nearest-Neighbour": [5.78, 1.70, 3.74],
            "Weighted-kNN-Regression": [4.22, 7.80, 6.01],
            "NeatNet": [8.10, 9.16, 8.63],
        },
    },
    "new-scene": {
        "measure": "rating 0-10 (higher is better)",
        "columns": ["abstract_1", "abstract_2", "Average"],
        "rows": {
            "Mean-Position": [2.04, 2.30, 2.17],
            "Random-User": [5.52, 6.24, 5.88],
            "kNN-Scene-Projection": [6.56, 7.32, 6.94],
            "NeatNet": [9.58, 9.72, 9.65],
        },
    },
}
PAPER_AVERAGE = {"new-object": "Average (paper's 4)", "new-scene": "Average (paper's scenes)"}


@dataclass
class Runs:
    """The same table from several runs: cell(method, column, metric) -> per-seed means."""

    key: str
    title: str
    columns: list[str]
    rows: list[str]
    paper_rows: list[str]
    tables: list[dict[str, Any]]

    def values(self, method: str, column: str, metric: str) -> list[float]:
        out = []
        for table in self.tables:
            cell = table["rows"].get(method, {}).get(column, {})
            if metric in cell and cell[metric]["mean"] is not None:
                out.append(cell[metric]["mean"])
        return out

    def mean(self, method: str, column: str, metric: str) -> float | None:
        v = self.values(method, column, metric)
        return float(np.mean(v)) if v else None

    def text(self, method: str, column: str, metric: str) -> str:
        v = self.values(method, column, metric)
        if not v:
            return "---"
        return f"{np.mean(v):.2f}" + (f" ± {np.std(v):.2f}" if len(v) > 1 else "")


def average_label(runs: Runs) -> str:
    """The average the paper reports: over its own columns when a run has more, else "Average"."""
    label = PAPER_AVERAGE.get(runs.key)
    return label if label in runs.columns else ("Average" if "Average" in runs.columns else runs.columns[-1])


def _named_scene_columns(table: dict[str, Any]) -> dict[str, Any]:
    """Runs before tables named every scene had a dining-only new-object table with bare object
    columns ("cup"): name the scene as later runs do ("dining: cup")."""
    if table["key"] != "new-object" or any(": " in c for c in table["columns"]):
        return table
    scene = table["title"].rsplit("(", 1)[-1].rstrip(")")
    named = {c: f"{scene}: {c}" for c in table["columns"]}
    rows = {m: {named.get(c, c): cell for c, cell in cells.items()} for m, cells in table["rows"].items()}
    averages = {label: [named[c] for c in columns] for label, columns in table["average_columns"].items()}
    return {**table, "columns": list(named.values()), "rows": rows, "average_columns": averages}


def load_runs(paths: list[Path]) -> tuple[list[dict[str, Any]], dict[str, Runs]]:
    results = [json.loads(Path(p).read_text()) for p in paths]
    for result in results:
        result["tables"] = [_named_scene_columns(t) for t in result["tables"]]
    by_key: dict[str, Runs] = {}
    for result in results:
        for table in result["tables"]:
            runs = by_key.get(table["key"])
            if runs is None:
                columns = table["columns"] + list(table["average_columns"])
                runs = by_key[table["key"]] = Runs(
                    table["key"], table["title"], columns, list(table["rows"]), table["paper_rows"], []
                )
            runs.tables.append(table)
    return results, by_key


def provenance(results: list[dict[str, Any]]) -> str:
    lines = ["| seed | split | epochs | dataset hash | code | command | wall time |", "|---|---|---|---|---|---|---|"]
    for r in results:
        split = f"{len(r['split']['train'])}/{len(r['split']['test'])}"
        lines.append(
            f"| {r['seed']} | {split} | {r['epochs']} | `{r['dataset_hash'][:12]}` | `{r.get('code_version', '?')}` "
            f"| `{r['command']}` | {r['wall_time_s']:.0f} s |"
        )
    return "\n".join(lines)


def side_by_side(runs: Runs) -> str:
    """Ours (error vs ideal, error vs own, proxy rating, nearest-ideal) beside the paper, on the average."""
    paper = PAPER.get(runs.key)
    average = average_label(runs)
    metrics = [
        m
        for m in ("ideal_error_cm", "error_cm", "proxy_rating", "nearest_ideal_error_cm")
        if any(runs.values(r, average, m) for r in runs.rows)
    ]
    names = {
        "ideal_error_cm": "error vs ideal (cm)",
        "error_cm": "error vs own (cm)",
        "proxy_rating": "proxy rating",
        "nearest_ideal_error_cm": "error vs closest ideal (cm)",
    }
    header = ["Method", *[f"ours: {names[m]}" for m in metrics]]
    if paper:
        header.append(f"paper: {paper['measure']}")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method in runs.rows:
        cells = [method if method in runs.paper_rows else f"{method} *"]
        cells += [runs.text(method, average, m) for m in metrics]
        if paper:
            value = paper["rows"].get(method, [None])[-1] if method in paper["rows"] else None
            cells.append(f"{value:.2f}" if value is not None else ("---" if method in paper["rows"] else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_column(runs: Runs, metric: str) -> str:
    header = ["Method", *runs.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method in runs.rows:
        lines.append("| " + " | ".join([method, *[runs.text(method, c, metric) for c in runs.columns]]) + " |")
    return "\n".join(lines)


def table2_beside_paper(runs: Runs) -> str:
    """The paper's Table 2 (error vs the user's own arrangement, cm) with ours in each cell."""
    paper = PAPER["new-object"]
    header = ["Method", *[f"{c}: ours / paper" for c in paper["columns"]]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method, values in paper["rows"].items():
        cells = [method]
        for column, value in zip(paper["columns"], values):
            cells.append(f"{runs.text(method, column, 'error_cm')} / {value:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def best(runs: Runs, column: str, metric: str, among: list[str]) -> list[str]:
    """Per seed: the method with the lowest value (highest for ratings) among `among`."""
    winners = []
    for table in runs.tables:
        scored = []
        for method in among:
            cell = table["rows"].get(method, {}).get(column, {})
            if metric in cell and cell[metric]["mean"] is not None:
                scored.append((cell[metric]["mean"], method))
        if scored:
            winners.append((max if metric == "proxy_rating" else min)(scored)[1])
    return winners


def findings(by_key: dict[str, Runs]) -> str:
    lines = []
    # 1. NeatNet best on average in every table (among the paper's rows, by the error vs the ideal)
    lines.append(
        "**1. NeatNet best on average in every table** (lowest mean error vs the simulated ideal among the "
        "paper's rows; Positive-Example is in Table 1's rows):"
    )
    lines.append("")
    for key, runs in by_key.items():
        average = average_label(runs)
        winners = best(runs, average, "ideal_error_cm", runs.paper_rows)
        neat = runs.mean("NeatNet", average, "ideal_error_cm")
        means = {m: runs.mean(m, average, "ideal_error_cm") for m in runs.paper_rows if m != "NeatNet"}
        others = {m: v for m, v in means.items() if v is not None}
        runner, runner_cm = min(others.items(), key=lambda item: item[1]) if others else (None, float("nan"))
        lines.append(
            f"- {runs.title}: NeatNet best in {winners.count('NeatNet')}/{len(winners)} seeds "
            f"(NeatNet {neat:.2f} cm; best other: {runner} {runner_cm:.2f} cm; "
            f"winners: {', '.join(winners)})."
            if neat is not None
            else f"- {runs.title}: no NeatNet row."
        )
    # 2. Pose-Graph tidy but not personalised
    known = by_key.get("known-scene")
    if known and known.mean("Pose-Graph", "Average", "nearest_ideal_error_cm") is not None:
        lines += [
            "",
            "**2. Pose-Graph tidy but not personalised** (error vs the closest participant's ideal = tidy for "
            "somebody; vs the user's own ideal = personalised), Table 1, cm:",
            "",
            "| scene | Pose-Graph vs closest ideal | Pose-Graph vs own ideal | NeatNet vs own ideal | "
            "Positive-Example vs own ideal |",
            "|---|---|---|---|---|",
        ]
        for column in known.columns:
            lines.append(
                f"| {column} | {known.text('Pose-Graph', column, 'nearest_ideal_error_cm')} | "
                f"{known.text('Pose-Graph', column, 'ideal_error_cm')} | {known.text('NeatNet', column, 'ideal_error_cm')} | "
                f"{known.text('Positive-Example', column, 'ideal_error_cm')} |"
            )
    # 3. NeatNet close to or better than Positive-Example on known scenes
    if known:
        lines += [
            "",
            "**3. NeatNet close to or better than Positive-Example on known scenes** (error vs the ideal, cm; "
            "the user's own example has their placement noise):",
            "",
        ]
        for column in known.columns:
            neat, pos = known.mean("NeatNet", column, "ideal_error_cm"), known.mean("Positive-Example", column, "ideal_error_cm")
            if neat is not None and pos is not None:
                pairs = list(
                    zip(
                        known.values("NeatNet", column, "ideal_error_cm"),
                        known.values("Positive-Example", column, "ideal_error_cm"),
                    )
                )
                wins = sum(a < b for a, b in pairs)
                lines.append(
                    f"- {column}: NeatNet {neat:.2f} vs Positive-Example {pos:.2f} "
                    f"(ratio {neat / pos:.2f}; NeatNet better in {wins}/{len(pairs)} seeds)."
                )
    # 4. Mean-Position worst on most objects / scenes
    lines += [
        "",
        "**4. Mean-Position worst on most objects** (columns where Mean-Position has the highest mean error vs "
        "the ideal among the paper's rows of that table, majority over seeds; Table 2 also without "
        "Random-Position, the only row that ignores the training data):",
        "",
    ]
    for key, runs in by_key.items():
        if "Mean-Position" not in runs.paper_rows:
            continue
        columns = [c for c in runs.columns if not c.startswith("Average")]
        among = [runs.paper_rows]
        if "Random-Position" in runs.paper_rows:
            among.append([m for m in runs.paper_rows if m != "Random-Position"])
        for rows in among:
            worst = [c for c in columns if _mostly_worst(runs, c, rows, "Mean-Position")]
            label = "" if rows is runs.paper_rows else " (without Random-Position)"
            lines.append(f"- {runs.title}{label}: worst on {len(worst)}/{len(columns)} ({', '.join(worst) or 'none'}).")
    return "\n".join(lines)


def _mostly_worst(runs: Runs, column: str, rows: list[str], method: str) -> bool:
    losers = []
    for table in runs.tables:
        scored = [
            (table["rows"][m][column]["ideal_error_cm"]["mean"], m)
            for m in rows
            if column in table["rows"].get(m, {}) and "ideal_error_cm" in table["rows"][m][column]
        ]
        if len(scored) > 1:
            losers.append(max(scored)[1])
    return losers.count(method) * 2 > len(losers)


def factor(truth: Any, user_id: str, column: str) -> str:
    """The label that shapes a column's scene most (the sidecar's scene_labels), e.g. "handedness right"."""
    scene = column.split(":")[0]
    labels = truth.labels(user_id)
    names = [n for n in truth.sidecar.key_labels(scene) if n in labels]
    return f"{names[0]} {labels[names[0]]}" if names else "unlabelled"


def by_preference(results: list[dict[str, Any]], truth: Any) -> str:
    """Error vs the ideal split by the test user's main label, per-user values pooled over seeds."""
    out = []
    for key in ("known-scene", "new-object", "unseen-object", "new-scene"):
        tables = [t for r in results for t in r["tables"] if t["key"] == key]
        if not tables:
            continue
        columns = [c for c in tables[0]["columns"] if key != "new-object" or c in PAPER["new-object"]["columns"]]
        groups: dict[tuple[str, str, str], list[float]] = {}
        methods = list(dict.fromkeys(m for t in tables for m in t["rows"]))  # every run's rows, first seen first
        for result, table in ((r, t) for r in results for t in r["tables"] if t["key"] == key):
            for method in methods:
                for column in columns:
                    cell = table["rows"].get(method, {}).get(column, {})
                    if "ideal_error_cm" not in cell:
                        continue
                    values = cell["ideal_error_cm"]["values"]
                    users = cell.get("users") or result["split"]["test"]
                    if len(users) != len(values):
                        continue  # not every test user answered: cannot align without recorded users
                    for user, value in zip(users, values):
                        label = factor(truth, user, column)
                        groups.setdefault((method, column, label), []).append(value)
        labels = sorted({k[2] for k in groups})
        header = ["Method", *[f"{c}: {lab}" for c in columns for lab in labels if any(k[1] == c and k[2] == lab for k in groups)]]
        lines = [f"**{tables[0]['title']}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method in methods:
            cells = [method]
            for c in columns:
                for lab in labels:
                    if any(k[1] == c and k[2] == lab for k in groups):
                        v = groups.get((method, c, lab))
                        cells.append(f"{np.mean(v):.1f} (n={len(v)})" if v else "---")
            lines.append("| " + " | ".join(cells) + " |")
        out += lines + [""]
    return "\n".join(out)


def summarise(paths: list[Path], truth: Any | None = None) -> str:
    results, by_key = load_runs(paths)
    out = ["## Runs", "", provenance(results), ""]
    for key, runs in by_key.items():
        out += [
            f"## {runs.title}",
            "",
            f"Average over the columns, mean over {len(runs.tables)} seed(s) ± sd over seeds; \\* = not in the paper's table.",
            "",
            side_by_side(runs),
            "",
        ]
        if key == "new-object":
            out += [
                "The paper's Table 2 beside ours (error vs the user's own arrangement, cm):",
                "",
                table2_beside_paper(runs),
                "",
            ]
        out += ["Per column, error vs the simulated ideal (cm):", "", per_column(runs, "ideal_error_cm"), ""]
    out += ["## Findings of section 4.4", "", findings(by_key), ""]
    if truth is not None:
        out += [
            "## Error vs the ideal by the test user's main label (cm, test users pooled over seeds)",
            "",
            by_preference(results, truth),
        ]
    return "\n".join(out)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path, help="results.json of each run")
    parser.add_argument("--truth", type=Path, help="the study's truth sidecar: adds the breakdown by preference")
    args = parser.parse_args(argv)
    truth = None
    if args.truth is not None:
        truth = GroundTruth.load(args.truth)
    print(summarise(args.results, truth))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
