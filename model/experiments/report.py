"""Writes an evaluation to results/<run>/: results.json, results.md, and PNG figures
(arrangements side by side as in the paper's appendix; the 2-d user space coloured by preference)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from model.experiments.tables import METRICS
from model.experiments.tasks import Evaluation, Figure
from sim_scenes.schema import Scene, hex_to_rgb


def write_report(evaluation: Evaluation, out_dir: Path, provenance: dict[str, Any]) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_paths = write_figures(evaluation, out_dir)
    payload = {
        **provenance,
        "split": {"train": evaluation.study.train_ids, "test": evaluation.study.test_ids},
        "checkpoints": evaluation.checkpoints,
        "neatnet_retries": evaluation.neatnet_retries,
        "coverage": {key: c.to_dict() for key, c in evaluation.coverage.items()},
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
    for key in ("command", "dataset", "dataset_hash", "truth", "seed", "epochs", "code_version", "started_at", "wall_time_s"):
        if key in provenance:
            lines.append(f"- {key}: `{provenance[key]}`")
    lines.append(f"- split: {len(evaluation.study.train_ids)} train / {len(evaluation.study.test_ids)} test users")
    hashes = provenance.get("checkpoint_sha256", {})
    for tag, path in evaluation.checkpoints.items():
        digest = f" (sha256 {hashes[tag][:16]}...)" if hashes.get(tag) else ""
        lines.append(f"- checkpoint {tag}: `{path}`{digest}")
    for tag, retries in evaluation.neatnet_retries.items():
        tried = ", ".join(f"lr {r['lr']:g} diverged" for r in retries)
        lines.append(f"- NeatNet {tag}: {tried}; trained with lr halved after each (recorded in results.json)")
    lines += ["", "## What ran", "", "```", *evaluation.coverage_lines(), "```", ""]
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
    import matplotlib  # noqa: PLC0415 matplotlib only where a figure is drawn

    matplotlib.use("Agg")
    figure_dir = out_dir / "figures"
    figure_dir.mkdir(parents=True, exist_ok=True)
    for stale in figure_dir.glob("*.png"):  # a rerun into the same folder must not keep old figures
        stale.unlink()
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


ROUND_SHAPES = {"cylinder", "sphere", "torus"}
PANEL_INCHES = 3.4
MAX_COLUMNS = 3


def _text_colour(colour: str) -> str:
    """Black on light objects, white on dark ones (the monitor, the keyboard)."""

    r, g, b = hex_to_rgb(colour)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _footprint(obj: Any, pose: Any, **style: Any) -> Any:
    """Top-down glyph of an object: circles for round shapes, a triangle for cones (so shape
    groupings are visible at a glance), the yaw-rotated rectangle for everything else."""
    from matplotlib.patches import Circle, Polygon  # noqa: PLC0415 matplotlib only where a figure is drawn

    sx, sy = obj.size[0] / 2, obj.size[1] / 2
    if obj.shape in ROUND_SHAPES:
        return Circle((pose.x, pose.y), max(sx, sy), **style)
    if obj.shape == "cone":
        r = max(sx, sy)
        return Polygon(
            [(pose.x + r * math.cos(a), pose.y + r * math.sin(a)) for a in (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)],
            closed=True,
            **style,
        )
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    corners = [(pose.x + c * px - s * py, pose.y + s * px + c * py) for px, py in ((-sx, -sy), (sx, -sy), (sx, sy), (-sx, sy))]
    return Polygon(corners, closed=True, **style)


def draw_arrangements(figure: Figure, scene: Scene, path: Path) -> None:
    """Top-down views side by side (the paper's appendix figures): the user's arrangement, their
    simulated ideal, then each method. Predicted objects are outlined in black; where only a few
    objects were predicted, a dashed outline and an arrow show where they belong (the reference)
    and each method panel's title gives its error in cm against that reference. Real objects
    are labelled; abstract ones are told apart by colour, size and glyph (box = square,
    cylinder/sphere = circle, cone = triangle). The person sits at the bottom (near) edge."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 matplotlib only where a figure is drawn
    from matplotlib.patches import Rectangle  # noqa: PLC0415 matplotlib only where a figure is drawn

    panels = list(figure.panels.items())
    columns = min(len(panels), MAX_COLUMNS)
    rows = math.ceil(len(panels) / columns)
    w, d = scene.surface.width, scene.surface.depth
    height = PANEL_INCHES * d / w + 0.7
    fig, axes = plt.subplots(rows, columns, figsize=(PANEL_INCHES * columns, height * rows + 0.4), squeeze=False)
    few = len(figure.highlight) <= 3
    for ax, (title, poses) in zip(axes.flat, panels):
        ax.add_patch(Rectangle((-w / 2, -d / 2), w, d, color=scene.surface.colour, alpha=0.35))
        is_method = title in figure.errors_cm and title != "User's arrangement"
        for object_id, pose in poses.items():
            obj = scene.object(object_id)
            predicted = object_id in figure.highlight and (is_method or few)
            ax.add_patch(
                _footprint(
                    obj,
                    pose,
                    facecolor=obj.colour,
                    edgecolor="black" if predicted else "dimgrey",
                    linewidth=1.8 if predicted else 0.4,
                    alpha=0.92,
                    zorder=2,
                )
            )
            if scene.kind != "abstract":
                ax.annotate(
                    obj.label, (pose.x, pose.y), fontsize=5.5, ha="center", va="center", color=_text_colour(obj.colour), zorder=4
                )
        if few and is_method:
            for object_id, truth in figure.reference.items():
                if object_id not in poses:
                    continue
                obj, pose = scene.object(object_id), poses[object_id]
                ax.add_patch(_footprint(obj, truth, fill=False, edgecolor="black", linestyle="--", linewidth=1.0, zorder=3))
                ax.annotate(
                    "",
                    xy=(pose.x, pose.y),
                    xytext=(truth.x, truth.y),
                    zorder=5,
                    arrowprops={"arrowstyle": "->", "color": "crimson", "linewidth": 1.2},
                )
        if title in figure.errors_cm:
            against = "ideal" if title == "User's arrangement" else figure.reference_label
            title = f"{title}\n{figure.errors_cm[title]:.1f} cm from the {against}"
        ax.set_xlim(-w / 2, w / 2)
        ax.set_ylim(-d / 2, d / 2)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.set_xlabel("x (m), person at the bottom edge", fontsize=6)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    note = "black outline: predicted" + ("; dashed: where it belongs; arrow: error" if few else "")
    fig.suptitle(f"{figure.title} - test user {figure.user_id}\n({note})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def draw_user_space(tag: str, space: dict[str, Any], path: Path) -> None:
    """The 2-d user preference space (posterior means), one colour per value of the labels that
    shape the scene (the truth sidecar's scene_labels); test users as large stars."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 matplotlib only where a figure is drawn

    vectors = np.asarray(space["vectors"], dtype=float)
    if vectors.shape[1] == 1:
        vectors = np.column_stack([vectors, np.zeros(len(vectors))])
    labels = [str(x) if x is not None else "unknown" for x in space["labels"]]
    palette = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(5.2, 5.4))
    for k, label in enumerate(sorted(set(labels))):
        for split, marker, size in (("train", "o", 22), ("test", "*", 140)):
            chosen = [i for i, (lab, s) in enumerate(zip(labels, space["split"])) if lab == label and s == split]
            if chosen:
                ax.scatter(
                    vectors[chosen, 0],
                    vectors[chosen, 1],
                    marker=marker,
                    s=size,
                    color=palette(k),
                    edgecolors="black" if split == "test" else "none",
                    linewidths=0.6,
                    label=f"{label} ({split}, {len(chosen)})",
                    alpha=0.85,
                    zorder=3 if split == "test" else 2,
                )
    ax.set_xlabel("u[0]" + (" (first two of %d dims)" % vectors.shape[1] if vectors.shape[1] > 2 else ""), fontsize=8)
    ax.set_ylabel("u[1]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.set_title(f"User preference space: {tag}\n(NeatNet encoder means, coloured by the ground truth's labels)", fontsize=8)
    # below the axes: inside, it hides the clusters it names
    ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text.lower()).strip("_")[:60]
