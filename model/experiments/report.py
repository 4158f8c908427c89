"""Writes an evaluation to results/<run>/: results.json, results.md, and PNG figures
(arrangements side by side as in the paper's appendix; the 2-d user space coloured by preference)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from model.experiments.tables import METRICS
from model.experiments.tasks import Evaluation, Figure
from sim_scenes.schema import Scene


def write_report(evaluation: Evaluation, out_dir: Path, provenance: dict[str, Any]) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_paths = write_figures(evaluation, out_dir)
    payload = {
        **provenance,
        "split": {"train": evaluation.study.train_ids, "test": evaluation.study.test_ids},
        "checkpoints": evaluation.checkpoints,
        "timings_s": {k: round(v, 3) for k, v in evaluation.timings.items()},
        "metrics": {m: METRICS[m] for m in {m for t in evaluation.tables for m in t.metrics()}},
        "tables": [t.to_dict() for t in evaluation.tables],
        "user_spaces": evaluation.user_spaces,
        "figures": [str(p.relative_to(out_dir)) for p in figure_paths],
    }
    json_path = out_dir / "results.json"
    json_path.write_text(json.dumps(payload, indent=1) + "\n")
    md_path = out_dir / "results.md"
    md_path.write_text(markdown(evaluation, provenance, [p.relative_to(out_dir) for p in figure_paths]))
    return {"json": json_path, "markdown": md_path}


def markdown(evaluation: Evaluation, provenance: dict[str, Any], figures: list[Path]) -> str:
    lines = ["# TidySim evaluation", ""]
    for key in ("command", "dataset", "dataset_hash", "truth", "seed", "epochs", "started_at", "wall_time_s"):
        if key in provenance:
            lines.append(f"- {key}: `{provenance[key]}`")
    lines.append(f"- split: {len(evaluation.study.train_ids)} train / {len(evaluation.study.test_ids)} test users")
    for tag, path in evaluation.checkpoints.items():
        lines.append(f"- checkpoint {tag}: `{path}`")
    lines.append("")
    for table in evaluation.tables:
        lines.append(f"## {table.title}")
        lines.append("")
        for metric in table.metrics():
            lines += [table.markdown(metric), ""]
        lines += [f"_{note}_" for note in table.notes]
        lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p})" for p in figures]
    return "\n".join(lines) + "\n"


def write_figures(evaluation: Evaluation, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    figure_dir = out_dir / "figures"
    figure_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for index, figure in enumerate(evaluation.figures):
        path = figure_dir / f"{index:02d}_{_slug(figure.title)}.png"
        draw_arrangements(figure, evaluation.study.scenes[figure.scene_id], path)
        paths.append(path)
    for tag, space in evaluation.user_spaces.items():
        path = figure_dir / f"user_space_{_slug(tag)}.png"
        draw_user_space(tag, space, path)
        paths.append(path)
    return paths


def draw_arrangements(figure: Figure, scene: Scene, path: Path) -> None:
    """Top-down view: surface, object footprints (rotated by yaw, in the object's colour), labels;
    predicted objects outlined in black."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    panels = list(figure.panels.items())
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.6 * scene.surface.depth / scene.surface.width + 0.8),
                             squeeze=False)
    w, d = scene.surface.width, scene.surface.depth
    for ax, (title, poses) in zip(axes[0], panels):
        ax.add_patch(Rectangle((-w / 2, -d / 2), w, d, color=scene.surface.colour, alpha=0.35))
        for object_id, pose in poses.items():
            obj = scene.object(object_id)
            sx, sy = obj.size[0] / 2, obj.size[1] / 2
            c, s = math.cos(pose.yaw), math.sin(pose.yaw)
            corners = [(pose.x + c * px - s * py, pose.y + s * px + c * py) for px, py in
                       ((-sx, -sy), (sx, -sy), (sx, sy), (-sx, sy))]
            predicted = object_id in figure.highlight
            ax.add_patch(Polygon(corners, closed=True, facecolor=obj.colour, edgecolor="black" if predicted else "grey",
                                 linewidth=1.6 if predicted else 0.5, alpha=0.9))
            ax.annotate(obj.label, (pose.x, pose.y), fontsize=5, ha="center", va="center")
        ax.set_xlim(-w / 2, w / 2)
        ax.set_ylim(-d / 2, d / 2)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"{figure.title} - test user {figure.user_id}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def draw_user_space(tag: str, space: dict[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    vectors = np.asarray(space["vectors"], dtype=float)
    labels = [str(x) if x is not None else "unknown" for x in space["labels"]]
    fig, ax = plt.subplots(figsize=(4.5, 4))
    for label in sorted(set(labels)):
        for split, marker in (("train", "o"), ("test", "*")):
            chosen = [i for i, (lab, s) in enumerate(zip(labels, space["split"])) if lab == label and s == split]
            if chosen:
                y = vectors[chosen, 1] if vectors.shape[1] > 1 else np.zeros(len(chosen))
                ax.scatter(vectors[chosen, 0], y, marker=marker, s=60 if split == "test" else 18,
                           label=f"{label} ({split})", alpha=0.8)
    ax.set_xlabel("u[0]")
    ax.set_ylabel("u[1]")
    ax.set_title(f"User space: {tag}", fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text.lower()).strip("_")[:60]
