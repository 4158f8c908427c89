"""`tidysim train`: train NeatNet on a study (database) or a dataset file.

    tidysim train --study sim75 --scenes dining office --epochs 2000
    tidysim train --data results/sim75.json --latent-dim 2 --plot-latent
    tidysim train --data results/sim75.json --resume results/runs/neatnet-sim75-seed0/checkpoint.pt --epochs 4000

Writes <out>/checkpoint.pt (self-describing, see docs/model.md), <out>/metrics.jsonl (one row per
epoch) and <out>/summary.json (held-out test users' error next to Mean-Position; the latent-space
separation with --plot-latent). The run's options are generated from
`model.train_config.TrainConfig`; torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from model.embeddings import OutOfVocabularyError
from model.train_config import TrainConfig
from model.user_space import plot_latent
from server import datasets, db
from server.cli import CliError
from server.config import get_settings
from server.options import add_options, config_from_args
from sim_scenes.dataset import load
from sim_scenes.truth import default_sidecar_path, load_study_truth, study_sidecar_path

if TYPE_CHECKING:
    from sim_scenes.dataset import Dataset

# NeatNetConfig fields with an option of their own (the others: --set FIELD=VALUE). Their types
# are written here because model.neatnet imports torch, which `tidysim --help` should not wait
# for; tests/server/test_train_commands.py checks them against NeatNetConfig.
NEATNET_OPTIONS: dict[str, tuple[type, str]] = {
    "lr": (float, "initial learning rate (default: 0.10 abstract, 0.08 real, 0.12 node masking)"),
    "latent_dim": (int, "user vector size (default 2)"),
    "beta": (float, "KL weight (default 0.01)"),
    "batch_users": (int, "users per batch (default 4; 6 with node masking)"),
}


def add_dataset_options(p: argparse.ArgumentParser) -> None:
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--study", help="study name in the database (exported with server.datasets.export_study)")
    source.add_argument("--data", help="dataset file (tidysim export format)")
    p.add_argument(
        "--truth",
        help="ground-truth sidecar of a simulated study (default, if present: <data>.truth.json for "
        "--data, <data_dir>/truth/<study>.json for --study)",
    )
    p.add_argument("--database-url", help="override TIDYSIM_DATABASE_URL for --study")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train NeatNet on a study or a dataset file (checkpoint, metrics.jsonl, latent plot)",
        description="Seeded participant split (paper: 67 train / 8 test), the paper's settings per scene kind "
        "(SGD momentum 0.9, ReduceLROnPlateau 0.5/100/80, 2000 epochs, batch 4 users) unless overridden.",
    )
    add_dataset_options(p)
    add_options(p, TrainConfig)
    for name, (kind, text) in NEATNET_OPTIONS.items():
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, help=text)
    p.add_argument(
        "--node-masking", action="store_true", help="the paper's new-object preset (node masking 0.1, lr 0.12, batch 6)"
    )
    p.add_argument("--scene-masking", action="store_true", help="the paper's new-scene preset (scene masking 0.2)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any other NeatNetConfig field, e.g. --set position_noise='{\"dining\": 0.03}' (JSON values)",
    )
    p.add_argument(
        "--plot-latent",
        nargs="?",
        const="",
        metavar="PNG",
        help="plot the user space coloured by the simulated truth (default <out>/latent.png)",
    )
    p.set_defaults(func=cmd_train)


# --- inputs -------------------------------------------------------------------------------------


def load_dataset(args: argparse.Namespace) -> Dataset:
    if args.data:
        try:
            return load(args.data)
        except FileNotFoundError:
            raise CliError(f"{args.data}: no such file") from None
        except (ValidationError, ValueError) as exc:
            raise CliError(f"{args.data}: not a valid TidySim dataset:\n{exc}") from None

    settings = get_settings()
    if args.database_url:
        settings = settings.model_copy(update={"database_url": args.database_url})
    db.ensure_schema(settings)
    with db.session_scope(settings) as session:
        return datasets.export_study(session, args.study)


def truth_path(args: argparse.Namespace) -> Path | None:
    """--truth, else the sidecar `tidysim simulate` wrote for this dataset or study, if present."""

    if args.truth:
        return Path(args.truth)
    guess = default_sidecar_path(Path(args.data)) if args.data else study_sidecar_path(get_settings().data_dir, args.study)
    return guess if guess.exists() else None


def neatnet_options_given(args: argparse.Namespace) -> dict[str, Any]:
    return {name: getattr(args, name) for name in NEATNET_OPTIONS if getattr(args, name) is not None}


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


def build_config(args: argparse.Namespace, dataset: Dataset, scenes: list[str] | None):  # NeatNetConfig
    """The paper's preset for the scenes' kind (the context for an own-scene study), then the
    CLI overrides."""
    from model.data import arrangement_counts
    from model.train import preset_for_scenes

    try:
        overrides = {**neatnet_options_given(args), **parse_config_settings(args.set, "--set")}
    except ValueError as exc:
        raise CliError(str(exc)) from None
    scene_ids = scenes or dataset.study.scenes
    return preset_for_scenes(
        [dataset.scene(s) for s in scene_ids],
        arrangements=arrangement_counts(dataset, [p.id for p in dataset.participants], scene_ids),
        node_masking=args.node_masking,
        scene_masking=args.scene_masking,
        **overrides,
    )


# --- the command --------------------------------------------------------------------------------


def cmd_train(args: argparse.Namespace) -> int:
    from model.checkpoint import TrainedNeatNet
    from model.evaluation import heldout_summary
    from model.train import TrainConfig, train

    dataset = load_dataset(args)
    scenes = scene_list(args.scenes)
    unknown = sorted(set(scenes or []) - {s.id for s in dataset.scenes})
    if unknown:
        raise CliError(
            f"--scenes: not scenes of this dataset: {', '.join(unknown)} (it has {', '.join(s.id for s in dataset.scenes)})"
        )
    if args.resume and neatnet_options_given(args):
        raise CliError("--resume keeps the checkpoint's configuration; only --epochs may change")
    out = Path(args.out_dir) if args.out_dir else Path("results/runs") / f"neatnet-{dataset.study.name}-seed{args.seed}"
    try:
        start_epoch = TrainedNeatNet.read_checkpoint(args.resume)["meta"]["epoch"] if args.resume else 0
        run = config_from_args(
            TrainConfig,
            args,
            neatnet=None if args.resume else build_config(args, dataset, scenes),
            scenes=scenes,
            out_dir=out,
            source=f"file {args.data}" if args.data else f"study {args.study}",
        )
        result = train(dataset, run)
    except (OutOfVocabularyError, ValueError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None
    trained = result.model
    summary: dict[str, Any] = {
        "checkpoint": str(result.checkpoint),
        "epochs": trained.meta["epoch"],
        "start_epoch": start_epoch,
        "steps": result.steps,
        "seconds": round(result.seconds, 2),
        "scenes": trained.meta["scenes"],
        "train_users": len(result.split.train),
        "final": result.history[-1] if result.history else None,
        "heldout": heldout_summary(trained, dataset) if result.split.test else None,  # --n-test 0: no test users
        "user_kl": trained.meta.get("user_kl"),
    }
    if args.plot_latent is not None:
        png = Path(args.plot_latent) if args.plot_latent else out / "latent.png"
        path = truth_path(args)
        try:
            truth = load_study_truth(path) if path else None
        except ValueError as exc:
            raise CliError(f"--truth {exc}") from None
        summary["latent"] = plot_latent(trained, dataset, png, truth)
        summary["latent"]["png"] = str(png)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print_summary(summary, out)
    print_decoder(trained.config, {} if args.resume else parse_config_settings(args.set, "--set"))
    return 0


def print_user_kl(report: dict[str, Any] | None) -> None:
    """The user vector's KL per dimension (model.train.user_kl_report) and, when it carries
    nothing, the warning (on stderr too, so a script's log shows it)."""
    if not report or not report.get("per_dimension"):
        return
    print("user vector: KL per latent dimension " + ", ".join(f"{v:.3f}" for v in report["per_dimension"]) + " nats")
    if report.get("warning"):
        print(f"warning: {report['warning']}")
        print(f"warning: {report['warning']}", file=sys.stderr)


def print_decoder(config: Any, given: dict[str, Any]) -> None:
    """Say when NeatNet's decoder sees the observed objects, and why when the study chose it
    (model.train.OWN_SCENES)."""
    from model.train import OWN_SCENE_EPOCHS  # noqa: PLC0415 torch, loaded by the training this follows

    if config.observed_input:
        why = (
            ""
            if "observed_input" in given
            else (": each participant arranged a scene of their own (--set observed_input=false for the paper's decoder)")
        )
        print(f"decoder: places from the objects observed in the target scene (observed_input){why}")
        if why and config.epochs == OWN_SCENE_EPOCHS and "epochs" not in given:
            print(
                f"epochs: {OWN_SCENE_EPOCHS}, not the paper's 2000: longer training fits the training "
                "participants' nouns, not new people's (--epochs N)"
            )


def print_summary(summary: dict[str, Any], out: Path) -> None:
    held = summary["heldout"]
    resumed = f" (resumed at epoch {summary['start_epoch']})" if summary["start_epoch"] else ""
    print(
        f"trained {summary['epochs']} epochs{resumed}, {summary['steps']} steps, this run {summary['seconds']:.1f} s, on "
        f"{summary['train_users']} users, scenes {', '.join(summary['scenes'])}"
    )
    if held is None:
        print("no held-out test users (--n-test 0): no held-out summary")
    elif held["neatnet_cm"] is None:
        print(f"held-out test users ({held['test_users']}): none arranged a scene a training user arranged: no summary")
    else:
        print(
            f"held-out test users ({held['test_users']}): NeatNet {held['neatnet_cm']:.2f} cm, NeatNet-No-Prefs "
            f"{held['no_prefs_cm']:.2f} cm, Mean-Position {held['mean_position_cm']:.2f} cm (mean position error)"
        )
    print_user_kl(summary.get("user_kl"))
    for factor, row in summary.get("latent", {}).get("separation", {}).items():
        print(
            f"latent space, {factor}: leave-one-out accuracy linear {row['accuracy']:.2f}, 5-NN {row['knn_accuracy']:.2f} "
            f"(majority {row['majority']:.2f}), silhouette {row['silhouette']:.2f}"
        )
    if "latent" in summary:
        print(f"latent plot: {summary['latent']['png']}")
    print(f"checkpoint: {summary['checkpoint']}\nmetrics: {out / 'metrics.jsonl'}\nsummary: {out / 'summary.json'}")
    sys.stdout.flush()
