"""`tidysim evaluate`: the paper's four experiments on a study (database) or a dataset file."""

from __future__ import annotations

import argparse
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path

from server.train_commands import load_dataset, parse_config_settings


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
    for option in ("study", "data", "truth", "seed", "epochs", "test_users", "population", "experiments", "out"):
        value = getattr(args, option, None)
        if value is not None:
            parts += [f"--{option.replace('_', '-')}", shlex.quote(str(value))]
    if args.no_neatnet:
        parts.append("--no-neatnet")
    for setting in getattr(args, "neatnet_set", []):
        parts += ["--neatnet-set", shlex.quote(setting)]
    return " ".join(parts)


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
    truth_path = _truth_path(args)
    truth = GroundTruth.load(truth_path) if truth_path else None
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("results") / f"{dataset.study.name}-seed{args.seed}-{stamp}"
    config = EvalConfig(seed=args.seed, epochs=args.epochs, population=args.population, experiments=experiments,
                        with_neatnet=not args.no_neatnet, neatnet_overrides=overrides)
    provenance = {
        "command": _command_line(args),
        "dataset": args.data or f"study {args.study}",
        "truth": str(truth_path) if truth_path else None,
    }
    evaluation = run_evaluation(dataset, truth, config, n_test=args.test_users, out_dir=out, provenance=provenance)
    for table in evaluation.tables:
        metric = "ideal_error_cm" if "ideal_error_cm" in table.metrics() else "error_cm"
        print(table.markdown(metric), end="\n\n")
    print(f"wrote {out}/results.json, results.md and {len(evaluation.figures) + len(evaluation.user_spaces)} figures")
    return 0
