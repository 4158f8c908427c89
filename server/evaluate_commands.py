"""`tidysim evaluate`: the paper's four experiments on any study's scenes (database) or a dataset file.
The run's options are generated from `model.experiments.tasks.EvalConfig` (EVAL_OPTIONS)."""

from __future__ import annotations

import argparse
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from model.experiments.data import GroundTruth
from model.experiments.tasks import EXPERIMENTS, EvalConfig
from server.cli import CliError
from server.options import add_options, config_from_args
from server.train_commands import add_dataset_options, load_dataset, parse_config_settings, truth_path

if TYPE_CHECKING:
    from sim_scenes.dataset import Dataset


WIDE_TABLE = 12  # columns a terminal table shows before it shows only the averages
# EvalConfig fields with an option of their own
EVAL_OPTIONS = {
    "seed": "split, training and random baselines (default 0)",
    "epochs": "NeatNet epochs (default: the paper's 2000)",
    "population": "Pose-Graph candidates (default 1000)",
    "with_neatnet": "baselines only (no NeatNet training)",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="run the paper's four experiments (Tables 1-4) and write results/<run>/",
        description="Seeded participant split (paper: 67 train / 8 test); every method of model.methods; "
        "tables of position error (cm, mean +- sd over test users) and, with a truth sidecar, error vs the "
        "simulated ideal and a proxy tidiness rating. Writes results.json, results.md and figures/*.png.",
    )

    add_dataset_options(p)
    add_options(p, EvalConfig, helps=EVAL_OPTIONS, flags={"with_neatnet": "--no-neatnet"})
    p.add_argument("--test-users", type=int, default=8, help="test participants (default 8, the paper's)")
    p.add_argument(
        "--experiments",
        default="known-scene,new-object,unseen-object,new-scene",
        help="comma-separated subset of the four experiments",
    )
    p.add_argument(
        "--objects",
        metavar="SCENE:OBJECT,...",
        help="new-object: mask only these objects (SCENE alone: every object of it; default: every object of every scene)",
    )
    p.add_argument(
        "--unseen",
        metavar="SCENE:OBJECT,...",
        help="unseen-object: also hold these objects out of all training data (besides the ones the scene "
        "definitions mark held_out)",
    )
    p.add_argument(
        "--neatnet-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a NeatNetConfig field for every NeatNet trained (repeatable; VALUE is JSON, e.g. latent_dim=4 or lr=0.05)",
    )
    p.add_argument("--out", help="output folder (default results/<study>-seed<seed>-<UTC time>)")
    p.set_defaults(func=cmd_evaluate)


# The options with a value that `_command_line` records, in the order it writes them.
_RECORDED_OPTIONS = (
    "study",
    "data",
    "truth",
    "seed",
    "epochs",
    "test_users",
    "population",
    "experiments",
    "objects",
    "unseen",
    "out",
)


def _command_line(args: argparse.Namespace) -> str:
    """The invocation, rebuilt from the parsed options (also right when called as a function)."""
    parts = ["tidysim", "evaluate"]
    for option in _RECORDED_OPTIONS:
        value = getattr(args, option, None)
        if value is not None:
            parts += [f"--{option.replace('_', '-')}", shlex.quote(str(value))]
    if args.with_neatnet is False:
        parts.append("--no-neatnet")
    for setting in getattr(args, "neatnet_set", []):
        parts += ["--neatnet-set", shlex.quote(setting)]
    return " ".join(parts)


def parse_object_list(text: str | None, dataset: Dataset, option: str, whole_scenes: bool) -> dict[str, list[str]] | None:
    """`dining:cup,office` -> {"dining": ["cup"], "office": [every object]} (a bare SCENE only with
    `whole_scenes`); ValueError naming the scene or object the dataset lacks."""
    if text is None:
        return None
    scenes = {s.id: s for s in dataset.scenes}
    chosen: dict[str, list[str]] = {}
    for item in (i.strip() for i in text.split(",") if i.strip()):
        scene_id, sep, object_id = item.partition(":")
        if scene_id not in scenes:
            raise ValueError(f"{option} {item!r}: no scene {scene_id!r} in this dataset (it has {', '.join(scenes)})")
        if not sep and not whole_scenes:
            raise ValueError(f"{option} {item!r}: expected SCENE:OBJECT")
        objects = scenes[scene_id].object_ids if not sep else [object_id]
        if object_id and object_id not in scenes[scene_id].object_ids:
            raise ValueError(
                f"{option} {item!r}: scene {scene_id!r} has no object {object_id!r} "
                f"(it has {', '.join(scenes[scene_id].object_ids)})"
            )
        chosen.setdefault(scene_id, [])
        chosen[scene_id] += [o for o in objects if o not in chosen[scene_id]]
    if not chosen:
        raise ValueError(f"{option}: no SCENE:OBJECT given")
    return chosen


def cmd_evaluate(args: argparse.Namespace) -> int:
    from model.experiments.run import run_evaluation

    experiments = tuple(e.strip() for e in args.experiments.split(",") if e.strip())
    unknown = [e for e in experiments if e not in EXPERIMENTS]
    if unknown:
        raise CliError(f"unknown experiments {unknown}; choose from {', '.join(EXPERIMENTS)}")
    try:
        overrides = parse_config_settings(args.neatnet_set, "--neatnet-set")
    except ValueError as exc:
        raise CliError(str(exc)) from None
    dataset = load_dataset(args)
    try:
        objects = parse_object_list(args.objects, dataset, "--objects", whole_scenes=True)
        unseen = parse_object_list(args.unseen, dataset, "--unseen", whole_scenes=False)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    sidecar = truth_path(args)
    try:
        truth = GroundTruth.load(sidecar, dataset) if sidecar else None
    except ValueError as exc:
        raise CliError(f"--truth {exc}") from None
    for problem in truth.sidecar.problems(dataset) if truth else []:
        print(f"tidysim: warning: {sidecar}: {problem}", file=sys.stderr)
    config = config_from_args(
        EvalConfig, args, helps=EVAL_OPTIONS, experiments=experiments, neatnet_overrides=overrides, objects=objects
    )
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("results") / f"{dataset.study.name}-seed{config.seed}-{stamp}"
    provenance = {
        "command": _command_line(args),
        "dataset": args.data or f"study {args.study}",
        "truth": str(sidecar) if sidecar else None,
    }
    evaluation = run_evaluation(dataset, truth, config, n_test=args.test_users, out_dir=out, provenance=provenance, unseen=unseen)
    print("\n".join(evaluation.coverage_lines()), end="\n\n")
    for table in evaluation.tables:
        metric = "ideal_error_cm" if "ideal_error_cm" in table.metrics() else "error_cm"
        wide = len(table.columns) > WIDE_TABLE
        print(table.markdown(metric, averages_only=wide), end="\n\n")
        if wide:
            print(f"({len(table.columns)} columns: averages shown; every column in results.md)", end="\n\n")
    print(f"wrote {out}/results.json, results.md and {len(evaluation.figures) + len(evaluation.user_spaces)} figures")
    return 0
