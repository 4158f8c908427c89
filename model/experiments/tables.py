"""Result tables: rows are methods, columns scenes or objects plus an average; each cell holds the
per-test-user values and reports mean +- sd."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

METRICS = {
    "error_cm": "position error vs the user's own arrangement (cm)",
    "ideal_error_cm": "position error vs the user's noise-free ideal (cm, ground truth)",
    "proxy_rating": "simulated tidiness rating 0-10 (PROXY: sim_scenes.simulated.proxy_rating of the ideal error)",
    "nearest_ideal_error_cm": "position error vs the closest of all simulated participants' ideals (cm): "
    "tidy for *somebody*, personalised or not",
}
LOWER_IS_BETTER = {"error_cm": True, "ideal_error_cm": True, "proxy_rating": False, "nearest_ideal_error_cm": True}


@dataclass
class Cell:
    """Per-test-user values of one method on one column, for every metric available."""

    values: dict[str, list[float]] = field(default_factory=dict)
    note: str | None = None  # why the method has no answer (NotApplicable)
    users: list[str] = field(default_factory=list)  # the test user behind each value (same order)

    def mean(self, metric: str) -> float | None:
        v = self.values.get(metric)
        return float(np.mean(v)) if v else None

    def sd(self, metric: str) -> float | None:
        v = self.values.get(metric)
        return float(np.std(v)) if v else None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"note": self.note} if self.note else {}
        if self.users:
            out["users"] = self.users
        for metric, v in self.values.items():
            out[metric] = {"mean": self.mean(metric), "sd": self.sd(metric), "n": len(v), "values": v}
        return out


@dataclass
class Table:
    key: str
    title: str
    columns: list[str]
    rows: dict[str, dict[str, Cell]] = field(default_factory=dict)  # method -> column -> cell
    average_columns: dict[str, list[str]] = field(default_factory=dict)  # label -> columns averaged
    notes: list[str] = field(default_factory=list)
    paper_rows: list[str] = field(default_factory=list)  # the paper's methods (others are extras)

    def cell(self, method: str, column: str) -> Cell:
        return self.rows.setdefault(method, {}).setdefault(column, Cell())

    def average(self, method: str, label: str) -> Cell:
        """Pooled over the averaged columns: per-user values of all of them (the paper's Average).
        Empty if any column has no answer, so averages compare like with like."""
        found = [self.rows.get(method, {}).get(c) for c in self.average_columns[label]]
        cells = [c for c in found if c is not None and c.values]
        pooled = Cell()
        if len(cells) < len(found):
            pooled.note = "not available for every column"
            return pooled
        for metric in cells[0].values:
            if all(metric in c.values for c in cells):
                pooled.values[metric] = [v for c in cells for v in c.values[metric]]
        pooled.users = [u for c in cells for u in c.users]
        return pooled

    def metrics(self) -> list[str]:
        present = {m for row in self.rows.values() for c in row.values() for m in c.values}
        return [m for m in METRICS if m in present]

    def best(self, metric: str, label: str) -> str | None:
        scored = [(self.average(m, label).mean(metric), m) for m in self.rows]
        scored = [(v, m) for v, m in scored if v is not None]
        if not scored:
            return None
        return (min if LOWER_IS_BETTER[metric] else max)(scored)[1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "title": self.title,
            "columns": self.columns,
            "average_columns": self.average_columns,
            "paper_rows": self.paper_rows,
            "notes": self.notes,
            "rows": {
                method: {
                    **{c: cells[c].to_dict() for c in self.columns if c in cells},
                    **{label: self.average(method, label).to_dict() for label in self.average_columns},
                }
                for method, cells in self.rows.items()
            },
        }

    def markdown(self, metric: str, averages_only: bool = False) -> str:
        """`averages_only`: just the average columns (a wide table in a terminal)."""
        columns = [] if averages_only else self.columns
        header = ["Method", *columns, *self.average_columns]
        lines = [f"**{self.title}** - {METRICS[metric]}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        best = {label: self.best(metric, label) for label in self.average_columns}
        for method, cells in self.rows.items():
            shown = method if method in self.paper_rows or not self.paper_rows else f"{method} *"
            row = [shown]
            for column in columns:
                row.append(_format(cells.get(column), metric))
            for label in self.average_columns:
                text = _format(self.average(method, label), metric)
                row.append(f"**{text}**" if best[label] == method else text)
            lines.append("| " + " | ".join(row) + " |")
        if self.paper_rows and any(m not in self.paper_rows for m in self.rows):
            lines += ["", "\\* not in the paper's table (extra baseline)."]
        return "\n".join(lines)


def _format(cell: Cell | None, metric: str) -> str:
    if cell is None or cell.mean(metric) is None:
        return "---"
    return f"{cell.mean(metric):.2f} ± {cell.sd(metric):.2f}"
