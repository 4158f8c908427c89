"""`tidysim evaluate`: the paper's four experiments on any study's scenes (database) or a dataset file."""

from __future__ import annotations

import argparse
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from server.train_commands import load_dataset, parse_config_settings

if TYPE_CHECKING:
    from sim_scenes.dataset import Dataset


WIDE_TABLE = 12  # columns a terminal table shows before it shows only the averages


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="run the paper's four experiments (Tables 1-4) and write results/<run>/",
        description="Seeded participant split (paper: 67 train / 8 test); every method of model.methods; "
        "tables of position error (cm, mean +- sd over test users) and, with a truth sidecar, error vs the "
        "simulated ideal and a proxy tidiness rating. Writes results.json, results.md and figures/*.png.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--study", help="study name in the database (exported with server.datasets.export_study)")
    source.add_argument("--data", help="dataset file (tidysim export format)")
    p.add_argument("--truth", help="ground-truth sidecar of a simulated study (default, if present: <data>.truth.json for --data, "
                   "<data_dir>/truth/<study>.json for --study)")
    p.add_argument("--seed", type=int, default=0, help="split, training and random baselines (default 0)")
    p.add_argument("--epochs", type=int, help="NeatNet epochs (default: the paper's 2000)")
    p.add_argument("--test-users", type=int, default=8, help="test participants (default 8, the paper's)")
    p.add_argument("--population", type=int, default=1000, help="Pose-Graph candidates (default 1000)")
    p.add_argument("--experiments", default="known-scene,new-object,unseen-object,new-scene",
                   help="comma-separated subset of the four experiments")
    p.add_argument("--objects", metavar="SCENE:OBJECT,...",
                   help="new-object: mask only these objects (SCENE alone: every object of it; default: every object "
                   "of every scene)")
    p.add_argument("--unseen", metavar="SCENE:OBJECT,...",
                   help="unseen-object: also hold these objects out of all training data (besides the ones the scene "
                   "definitions mark held_out)")
    p.add_argument("--no-neatnet", action="store_true", help="baselines only (no NeatNet training)")
    p.add_argument("--neatnet-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a NeatNetConfig field for every NeatNet trained (repeatable; VALUE is JSON, "
                   "e.g. latent_dim=4 or lr=0.05)")
    p.add_argument("--out", help="output folder (default results/<study>-seed<seed>-<UTC time>)")
    p.add_argument("--database-url", help="override TIDYSIM_DATABASE_URL for --study")
    p.set_defaults(func=cmd_evaluate)


def _truth_path(args: argparse.Namespace) -> Path | None:
    if args.truth:
        return Path(args.truth)
    if args.data:
        from model.experiments.data import default_truth_path

        guess = default_truth_path(Path(args.data))
    else:
        from server.config import get_settings

        guess = Path(get_settings().data_dir) / "truth" / f"{args.study}.json"  # where `tidysim simulate` writes it
    return guess if guess.exists() else None


def _command_line(args: argparse.Namespace) -> str:
    """The invocation, rebuilt from the parsed options (also right when called as a function)."""
    parts = ["tidysim", "evaluate"]
    for option in ("study", "data", "truth", "seed", "epochs", "test_users", "population", "experiments", "objects",
                   "unseen", "out"):
        value = getattr(args, option, None)
        if value is not None:
            parts += [f"--{option.replace('_', '-')}", shlex.quote(str(value))]
    if args.no_neatnet:
        parts.append("--no-neatnet")
    for setting in getattr(args, "neatnet_set", []):
        parts += ["--neatnet-set", shlex.quote(setting)]
    return " ".join(parts)


def parse_object_list(text: str | None, dataset: Dataset, option: str, whole_scenes: bool) -> dict[str, list[str]] | None:
    """"dining:cup,office" -> {"dining": ["cup"], "office": [every object]} (a bare SCENE only with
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
            raise ValueError(f"{option} {item!r}: scene {scene_id!r} has no object {object_id!r} "
                             f"(it has {', '.join(scenes[scene_id].object_ids)})")
        chosen.setdefault(scene_id, [])
        chosen[scene_id] += [o for o in objects if o not in chosen[scene_id]]
    if not chosen:
        raise ValueError(f"{option}: no SCENE:OBJECT given")
    return chosen


def cmd_evaluate(args: argparse.Namespace) -> int:
    from model.experiments.data import GroundTruth
    from model.experiments.run import run_evaluation
    from model.experiments.tasks import EXPERIMENTS, EvalConfig

    experiments = tuple(e.strip() for e in args.experiments.split(",") if e.strip())
    unknown = [e for e in experiments if e not in EXPERIMENTS]
    if unknown:
        print(f"tidysim: error: unknown experiments {unknown}; choose from {', '.join(EXPERIMENTS)}", file=sys.stderr)
        return 2
    try:
        overrides = parse_config_settings(args.neatnet_set, "--neatnet-set")
    except ValueError as exc:
        print(f"tidysim: error: {exc}", file=sys.stderr)
        return 2
    dataset = load_dataset(args)
    try:
        objects = parse_object_list(args.objects, dataset, "--objects", whole_scenes=True)
        unseen = parse_object_list(args.unseen, dataset, "--unseen", whole_scenes=False)
    except ValueError as exc:
        print(f"tidysim: error: {exc}", file=sys.stderr)
        return 2
    truth_path = _truth_path(args)
    try:
        truth = GroundTruth.load(truth_path, dataset) if truth_path else None
    except ValueError as exc:
        print(f"tidysim: error: --truth {exc}", file=sys.stderr)
        return 2
    for problem in truth.sidecar.problems(dataset) if truth else []:
        print(f"tidysim: warning: {truth_path}: {problem}", file=sys.stderr)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("results") / f"{dataset.study.name}-seed{args.seed}-{stamp}"
    config = EvalConfig(seed=args.seed, epochs=args.epochs, population=args.population, experiments=experiments,
                        with_neatnet=not args.no_neatnet, neatnet_overrides=overrides, objects=objects)
    provenance = {
        "command": _command_line(args),
        "dataset": args.data or f"study {args.study}",
        "truth": str(truth_path) if truth_path else None,
    }
    evaluation = run_evaluation(dataset, truth, config, n_test=args.test_users, out_dir=out, provenance=provenance,
                                unseen=unseen)
    print("\n".join(evaluation.coverage_lines()), end="\n\n")
    for table in evaluation.tables:
        metric = "ideal_error_cm" if "ideal_error_cm" in table.metrics() else "error_cm"
        wide = len(table.columns) > WIDE_TABLE
        print(table.markdown(metric, averages_only=wide), end="\n\n")
        if wide:
            print(f"({len(table.columns)} columns: averages shown; every column in results.md)", end="\n\n")
    print(f"wrote {out}/results.json, results.md and {len(evaluation.figures) + len(evaluation.user_spaces)} figures")
    return 0
