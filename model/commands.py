"""`tidysim train`: train NeatNet on a study (database) or a dataset file.

    tidysim train --study sim75 --scenes dining office --epochs 2000
    tidysim train --data results/sim75.json --latent-dim 2 --plot-latent
    tidysim train --data results/sim75.json --resume results/runs/neatnet-sim75-seed0/checkpoint.pt --epochs 4000

Writes <out>/checkpoint.pt (self-describing, see docs/model.md), <out>/metrics.jsonl (one row per
epoch) and <out>/summary.json (held-out test users' error next to Mean-Position; the latent-space
separation with --plot-latent). torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from model.train import TrainedNeatNet
    from sim_scenes.dataset import Dataset
    from sim_scenes.simulated import Truth

# CLI option -> NeatNetConfig field (None: keep the preset's value)
CONFIG_OPTIONS = {"lr": "lr", "latent_dim": "latent_dim", "beta": "beta", "batch_users": "batch_users"}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train NeatNet on a study or a dataset file (checkpoint, metrics.jsonl, latent plot)",
        description="Seeded participant split (paper: 67 train / 8 test), the paper's settings per scene kind "
        "(SGD momentum 0.9, ReduceLROnPlateau 0.5/100/80, 2000 epochs, batch 4 users) unless overridden.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--study", help="study name in the database (exported with server.datasets.export_study)")
    source.add_argument("--data", help="dataset file (tidysim export format)")
    p.add_argument("--scenes", nargs="+", help="scenes to train on (default: all of the study's; commas also separate)")
    p.add_argument("--n-test", type=int, default=8, help="participants held out of training (default 8, the paper's)")
    p.add_argument("--seed", type=int, default=0, help="split, initialisation and augmentation (default 0)")
    p.add_argument("--epochs", type=int, help="epochs (default: the paper's 2000; with --resume: train up to this many)")
    p.add_argument("--lr", type=float, help="initial learning rate (default: 0.10 abstract, 0.08 real, 0.12 node masking)")
    p.add_argument("--latent-dim", type=int, help="user vector size (default 2)")
    p.add_argument("--beta", type=float, help="KL weight (default: 0.08 abstract, 0.01 real)")
    p.add_argument("--batch-users", type=int, help="users per batch (default 4; 6 with node masking)")
    p.add_argument("--node-masking", action="store_true", help="the paper's new-object preset (node masking 0.1, lr 0.12, batch 6)")
    p.add_argument("--scene-masking", action="store_true", help="the paper's new-scene preset (scene masking 0.2)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other NeatNetConfig field, e.g. --set position_noise='{\"dining\": 0.03}' (JSON values)")
    p.add_argument("--out", help="output folder (default results/runs/neatnet-<study>-seed<seed>)")
    p.add_argument("--resume", help="checkpoint to continue from (same dataset; its config and split are kept)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="epochs between checkpoints (default 100)")
    p.add_argument("--embeddings", help="word vectors (default: Settings.embeddings, GloVe 6B 50-d)")
    p.add_argument("--device", help="cpu or cuda (default: cuda when available)")
    p.add_argument("--threads", type=int, default=1, help="CPU threads while training (default 1: fastest for these tiny graphs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--plot-latent", nargs="?", const="", metavar="PNG",
                   help="plot the user space coloured by the simulated truth (default <out>/latent.png)")
    p.add_argument("--truth", help="ground-truth sidecar of a simulated study (default, if present: <data>.truth.json for "
                   "--data, <data_dir>/truth/<study>.json for --study)")
    p.add_argument("--database-url", help="override TIDYSIM_DATABASE_URL for --study")
    p.set_defaults(func=cmd_train)


# --- inputs -------------------------------------------------------------------------------------


def load_dataset(args: argparse.Namespace) -> Dataset:
    from server.cli import CliError

    if args.data:
        from pydantic import ValidationError

        from sim_scenes.dataset import load

        try:
            return load(args.data)
        except FileNotFoundError:
            raise CliError(f"{args.data}: no such file") from None
        except (ValidationError, ValueError) as exc:
            raise CliError(f"{args.data}: not a valid TidySim dataset:\n{exc}") from None
    from server import db, datasets
    from server.config import get_settings

    settings = get_settings()
    if args.database_url:
        settings = settings.model_copy(update={"database_url": args.database_url})
    db.ensure_schema(settings)
    with db.session_scope(settings) as session:
        return datasets.export_study(session, args.study)


def truth_path(args: argparse.Namespace) -> Path | None:
    if args.truth:
        return Path(args.truth)
    if args.data:
        data = Path(args.data)
        guess = data.with_name(data.stem + ".truth.json")  # where `tidysim simulate --export` puts it
    else:
        from server.config import get_settings

        guess = Path(get_settings().data_dir) / "truth" / f"{args.study}.json"
    return guess if guess.exists() else None


def scene_list(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    return [s for v in values for s in v.split(",") if s]


def parse_config_settings(settings: list[str], option: str) -> dict[str, Any]:
    """["latent_dim=4", "lr=0.05"] -> {"latent_dim": 4, "lr": 0.05}, checked against NeatNetConfig;
    a VALUE that is not JSON is a plain string (e.g. kl_reduction=per_user)."""
    from model.neatnet import NeatNetConfig

    known = {f.name for f in dataclasses.fields(NeatNetConfig)}
    overrides: dict[str, Any] = {}
    for setting in settings:
        name, sep, text = setting.partition("=")
        if not sep or name not in known:
            raise ValueError(f"{option} {setting!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(known))}")
        try:
            overrides[name] = json.loads(text)
        except json.JSONDecodeError:
            overrides[name] = text
    return overrides


def build_config(args: argparse.Namespace, dataset: Dataset, scenes: list[str] | None):  # noqa: ANN201 - NeatNetConfig
    """The paper's preset for the scenes' kind, then the CLI overrides."""
    from model.train import preset_for_scenes
    from server.cli import CliError

    overrides: dict[str, Any] = {field: getattr(args, option) for option, field in CONFIG_OPTIONS.items() if getattr(args, option) is not None}
    try:
        overrides.update(parse_config_settings(args.set, "--set"))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    scene_defs = [dataset.scene(s) for s in (scenes or dataset.study.scenes)]
    return preset_for_scenes(scene_defs, node_masking=args.node_masking, scene_masking=args.scene_masking, **overrides)


# --- the command --------------------------------------------------------------------------------


def cmd_train(args: argparse.Namespace) -> int:
    from model.train import heldout_summary, train_neatnet
    from server.cli import CliError

    dataset = load_dataset(args)
    scenes = scene_list(args.scenes)
    unknown = sorted(set(scenes or []) - {s.id for s in dataset.scenes})
    if unknown:
        raise CliError(f"--scenes: not scenes of this dataset: {', '.join(unknown)} (it has {', '.join(s.id for s in dataset.scenes)})")
    out = Path(args.out) if args.out else Path("results/runs") / f"neatnet-{dataset.study.name}-seed{args.seed}"
    config = None if args.resume else build_config(args, dataset, scenes)
    if args.resume and any(getattr(args, o) is not None for o in CONFIG_OPTIONS):
        raise CliError("--resume keeps the checkpoint's configuration; only --epochs may change")
    from model.embeddings import OutOfVocabularyError
    from model.train import TrainedNeatNet

    try:
        start_epoch = TrainedNeatNet.read_checkpoint(args.resume)["meta"]["epoch"] if args.resume else 0
        result = train_neatnet(
            dataset, config, scenes=scenes, seed=args.seed, n_test=args.n_test, out_dir=out, progress=not args.no_progress,
            resume=args.resume, embeddings=args.embeddings, device=args.device, checkpoint_every=args.checkpoint_every,
            epochs=args.epochs, threads=args.threads, source=f"file {args.data}" if args.data else f"study {args.study}",
        )  # fmt: skip
    except (OutOfVocabularyError, ValueError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None
    trained = result.model
    summary: dict[str, Any] = {
        "checkpoint": str(result.checkpoint), "epochs": trained.meta["epoch"], "start_epoch": start_epoch, "steps": result.steps,
        "seconds": round(result.seconds, 2), "scenes": trained.meta["scenes"], "train_users": len(result.split.train),
        "final": result.history[-1] if result.history else None, "heldout": heldout_summary(trained, dataset),
    }
    if args.plot_latent is not None:
        png = Path(args.plot_latent) if args.plot_latent else out / "latent.png"
        path = truth_path(args)
        summary["latent"] = plot_latent(trained, dataset, png, load_truth_file(path) if path else None)
        summary["latent"]["png"] = str(png)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print_summary(summary, out)
    return 0


def load_truth_file(path: Path) -> Truth:
    from sim_scenes.simulated import load_truth

    return load_truth(path)


def print_summary(summary: dict[str, Any], out: Path) -> None:
    held = summary["heldout"]
    resumed = f" (resumed at epoch {summary['start_epoch']})" if summary["start_epoch"] else ""
    print(f"trained {summary['epochs']} epochs{resumed}, {summary['steps']} steps, this run {summary['seconds']:.1f} s, on "
          f"{summary['train_users']} users, scenes {', '.join(summary['scenes'])}")  # fmt: skip
    print(f"held-out test users ({held['test_users']}): NeatNet {held['neatnet_cm']:.2f} cm, NeatNet-No-Prefs "
          f"{held['no_prefs_cm']:.2f} cm, Mean-Position {held['mean_position_cm']:.2f} cm (mean position error)")  # fmt: skip
    for factor, row in summary.get("latent", {}).get("separation", {}).items():
        print(f"latent space, {factor}: leave-one-out accuracy linear {row['accuracy']:.2f}, 5-NN {row['knn_accuracy']:.2f} "
              f"(majority {row['majority']:.2f}), silhouette {row['silhouette']:.2f}")  # fmt: skip
    if "latent" in summary:
        print(f"latent plot: {summary['latent']['png']}")
    print(f"checkpoint: {summary['checkpoint']}\nmetrics: {out / 'metrics.jsonl'}\nsummary: {out / 'summary.json'}")
    sys.stdout.flush()


# --- the user space -----------------------------------------------------------------------------


def separation(points: np.ndarray, labels: list[str]) -> dict[str, float]:
    """How well a truth factor separates in the user space: leave-one-out accuracy of a linear
    classifier (logistic regression) and of 5-nearest-neighbours (separate clusters that no
    single line divides), the majority-class rate for reference, and the silhouette score of the
    truth labels (1 = tight separate clusters, 0 = overlapping)."""
    import numpy as np
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import silhouette_score
    from sklearn.model_selection import LeaveOneOut, cross_val_score
    from sklearn.neighbors import KNeighborsClassifier

    y = np.asarray(labels)
    values, counts = np.unique(y, return_counts=True)
    result = {"n": len(y), "majority": float(counts.max() / len(y)), "counts": dict(zip(values.tolist(), counts.tolist()))}
    if len(values) < 2 or counts.min() < 2:
        return {**result, "accuracy": float("nan"), "knn_accuracy": float("nan"), "silhouette": float("nan")}
    accuracy = cross_val_score(LogisticRegression(C=100.0), points, y, cv=LeaveOneOut()).mean()
    k = max(1, min(5, int(counts.min()) - 1))  # a left-out point of a small class must still be able to win the vote
    knn = cross_val_score(KNeighborsClassifier(n_neighbors=k), points, y, cv=LeaveOneOut()).mean()
    return {**result, "accuracy": float(accuracy), "knn_accuracy": float(knn), "silhouette": float(silhouette_score(points, y))}


def user_space(trained: TrainedNeatNet, dataset: Dataset) -> tuple[list[str], np.ndarray]:
    """Every eligible participant's posterior mean u from all their trained scenes: (ids, [U, L])."""
    from model.train import user_examples

    split = trained.split
    ids = sorted(split.train + split.test)
    scene_ids = trained.meta["scenes"]
    return ids, trained.user_vectors([user_examples(dataset, pid, scene_ids) for pid in ids])


# the simulated preference factors each kind of scene shows (docs/simulated-participants.md);
# the first is the one the paper's user-space figure shows
TRUTH_FACTORS = {"real": ("handedness", "spacing"), "abstract": ("grouping", "line_axis", "size_order", "group_flip")}


def plot_latent(trained: TrainedNeatNet, dataset: Dataset, png: Path, truth: Truth | None) -> dict[str, Any]:
    """Scatter of the user space (first two principal axes when latent_dim > 2), one panel per
    truth factor that the scenes show and that varies in the study, coloured by that factor
    (training users as dots, test users as crosses); one uncoloured panel without a truth.
    Returns the separation of each factor (see `separation`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ids, u = user_space(trained, dataset)
    points, axes_label = u, ("u[0]", "u[1]")
    if u.shape[1] > 2:
        centred = u - u.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        points, axes_label = centred @ vt[:2].T, ("principal axis 1", "principal axis 2")
    elif u.shape[1] == 1:
        points = np.column_stack([u[:, 0], np.zeros(len(u))])
    kinds = {dataset.scene(s).kind for s in trained.meta["scenes"]}
    profiles = {}
    if truth is not None:
        external = truth.by_participant_id()
        profiles = {pid: truth.profiles[external[pid]] for pid in ids if pid in external and external[pid] in truth.profiles}
    varying = [f for kind in ("real", "abstract") if kind in kinds for f in TRUTH_FACTORS[kind]
               if len({str(getattr(p, f)) for p in profiles.values()}) > 1]
    test = set(trained.split.test)
    panels = varying or ["users"]
    columns = min(len(panels), 3)
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 4.6 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    result: dict[str, Any] = {"latent_dim": int(u.shape[1]), "users": len(ids), "separation": {}}
    for ax, factor in zip(axes.flat, panels):
        if factor == "users":
            labels = ["test" if pid in test else "train" for pid in ids]
        else:
            labels = [str(getattr(profiles[pid], factor)) if pid in profiles else "unknown" for pid in ids]
            known = [i for i, label in enumerate(labels) if label != "unknown"]
            result["separation"][factor] = separation(u[known], [labels[i] for i in known])
        for j, value in enumerate(sorted(set(labels))):
            colour = f"C{j}"
            for is_test, marker in ((False, "o"), (True, "x")):
                sel = [i for i, pid in enumerate(ids) if labels[i] == value and (pid in test) == is_test]
                if sel:
                    ax.scatter(points[sel, 0], points[sel, 1], c=colour, marker=marker, s=28, alpha=0.85,
                               label=f"{value} ({'test' if is_test else 'train'}, {len(sel)})")
        title = factor if factor == "users" else f"{factor} (simulated truth)"
        if factor in result["separation"]:
            sep = result["separation"][factor]
            title += f"\naccuracy linear {sep['accuracy']:.2f}, 5-NN {sep['knn_accuracy']:.2f}, silhouette {sep['silhouette']:.2f}"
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
