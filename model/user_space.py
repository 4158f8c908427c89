"""NeatNet's user space: every participant's posterior preference vector u, how well the labels
of the study's truth sidecar separate in it, and the figure (`tidysim train --plot-latent`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

if TYPE_CHECKING:
    from model.checkpoint import TrainedNeatNet
    from sim_scenes.dataset import Dataset
    from sim_scenes.truth import StudyTruth


class Separation(TypedDict):
    """`separation`'s answer (NaN for the scores when a label has fewer than two participants)."""

    n: int
    majority: float
    counts: dict[str, int]
    accuracy: float
    knn_accuracy: float
    silhouette: float


def separation(points: np.ndarray, labels: list[str]) -> Separation:
    """How well a truth factor separates in the user space: leave-one-out accuracy of a linear
    classifier (logistic regression) and of 5-nearest-neighbours (separate clusters that no
    single line divides), the majority-class rate for reference, and the silhouette score of the
    truth labels (1 = tight separate clusters, 0 = overlapping)."""
    from sklearn.linear_model import LogisticRegression  # noqa: PLC0415 scikit-learn only where it fits
    from sklearn.metrics import silhouette_score  # noqa: PLC0415 scikit-learn only where it fits
    from sklearn.model_selection import LeaveOneOut, cross_val_score  # noqa: PLC0415 scikit-learn only where it fits
    from sklearn.neighbors import KNeighborsClassifier  # noqa: PLC0415 scikit-learn only where it fits

    y = np.asarray(labels)
    values, counts = np.unique(y, return_counts=True)
    n, majority, per_label = len(y), float(counts.max() / len(y)), dict(zip(values.tolist(), counts.tolist()))
    if len(values) < 2 or counts.min() < 2:
        nan = float("nan")
        return Separation(n=n, majority=majority, counts=per_label, accuracy=nan, knn_accuracy=nan, silhouette=nan)
    accuracy = cross_val_score(LogisticRegression(C=100.0), points, y, cv=LeaveOneOut()).mean()
    k = max(1, min(5, int(counts.min()) - 1))  # a left-out point of a small class must still be able to win the vote
    knn = cross_val_score(KNeighborsClassifier(n_neighbors=k), points, y, cv=LeaveOneOut()).mean()
    return Separation(
        n=n,
        majority=majority,
        counts=per_label,
        accuracy=float(accuracy),
        knn_accuracy=float(knn),
        silhouette=float(silhouette_score(points, y)),
    )


def user_space(trained: TrainedNeatNet, dataset: Dataset) -> tuple[list[str], np.ndarray]:
    """Every eligible participant's posterior mean u from all their trained scenes: (ids, [U, L])."""
    from model.evaluation import participant_examples  # noqa: PLC0415 keeps torch out of the web app's start (server.user_space)

    split = trained.recorded_split()
    ids = sorted(split.train + split.test)
    scene_ids = trained.meta["scenes"]
    return ids, trained.user_vectors([participant_examples(dataset, pid, scene_ids) for pid in ids])


def plane(u: np.ndarray) -> tuple[np.ndarray, tuple[str, str]]:
    """The user space as 2-d points: u itself for a 2-d space, else its first two principal axes
    (a 1-d space on a line). Returns (points [U, 2], the axes' names)."""

    if u.shape[1] > 2:
        centred = u - u.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        return centred @ vt[:2].T, ("principal axis 1", "principal axis 2")
    if u.shape[1] == 1:
        return np.column_stack([u[:, 0], np.zeros(len(u))]), ("u[0]", "")
    return u, ("u[0]", "u[1]")


def participant_labels(truth: StudyTruth, dataset: Dataset, ids: list[str]) -> dict[str, dict[str, str]]:
    """Participant id -> the sidecar's labels (values as text) for those it knows."""
    external = {p.id: p.external_id for p in dataset.participants}
    found = {pid: truth.find(pid, external.get(pid)) for pid in ids}
    return {pid: {k: str(v) for k, v in person.labels.items()} for pid, person in found.items() if person is not None}


def label_panels(truth: StudyTruth, labels: dict[str, dict[str, str]], scene_ids: list[str]) -> list[str]:
    """Every label that varies among the participants: the ones that shape the trained scenes
    (the sidecar's scene_labels) first."""
    first = [n for s in scene_ids for n in truth.scene_labels.get(s, [])]
    names = list(dict.fromkeys(first + [n for person in labels.values() for n in person]))
    return [n for n in names if len({person.get(n) for person in labels.values()} - {None}) > 1]


def plot_latent(trained: TrainedNeatNet, dataset: Dataset, png: Path, truth: StudyTruth | None) -> dict[str, Any]:
    """Scatter of the user space (first two principal axes when latent_dim > 2), one panel per
    label of the truth sidecar that varies in the study, coloured by that label (training users
    as dots, test users as crosses); one uncoloured panel without a sidecar. Returns each label's
    separation (see `separation`: the linear probe's leave-one-out accuracy among others)."""
    import matplotlib  # noqa: PLC0415 matplotlib only where a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 matplotlib only where a figure is drawn

    ids, u = user_space(trained, dataset)
    points, axes_label = plane(u)
    labels_of = participant_labels(truth, dataset, ids) if truth is not None else {}
    varying = label_panels(truth, labels_of, trained.meta["scenes"]) if truth is not None else []
    test = set(trained.recorded_split().test)
    panels = varying or ["users"]
    columns = min(len(panels), 3)
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 4.6 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    result: dict[str, Any] = {"latent_dim": int(u.shape[1]), "users": len(ids), "separation": {}}
    for ax, factor in zip(axes.flat, panels):
        if factor == "users":
            labels = ["test" if pid in test else "train" for pid in ids]
        else:
            labels = [labels_of.get(pid, {}).get(factor, "unknown") for pid in ids]
            known = [i for i, label in enumerate(labels) if label != "unknown"]
            result["separation"][factor] = separation(u[known], [labels[i] for i in known])
        for j, value in enumerate(sorted(set(labels))):
            colour = f"C{j}"
            for is_test, marker in ((False, "o"), (True, "x")):
                sel = [i for i, pid in enumerate(ids) if labels[i] == value and (pid in test) == is_test]
                if sel:
                    ax.scatter(
                        points[sel, 0],
                        points[sel, 1],
                        c=colour,
                        marker=marker,
                        s=28,
                        alpha=0.85,
                        label=f"{value} ({'test' if is_test else 'train'}, {len(sel)})",
                    )
        title = factor if factor == "users" else f"{factor} (ground truth)"
        if factor in result["separation"]:
            sep = result["separation"][factor]
            title += (
                f"\naccuracy linear {sep['accuracy']:.2f}, 5-NN {sep['knn_accuracy']:.2f}, silhouette {sep['silhouette']:.2f}"
            )
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(axes_label[0])
        ax.set_ylabel(axes_label[1])
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    fig.suptitle(f"NeatNet user space: {dataset.study.name}, scenes {', '.join(trained.meta['scenes'])}", fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return result
