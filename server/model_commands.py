"""`tidysim models ...`: fit any registered method on a study, register, list and activate versions."""

from __future__ import annotations

import argparse
import inspect
import json
import tempfile
from pathlib import Path

from model.methods.base import REGISTRY, available_methods, get_method, save_method
from server import crud, datasets, model_registry
from server.config import get_settings
from server.db import ensure_schema, session_scope
from server.train_commands import parse_config_settings, print_decoder, print_user_kl


def register(subparsers: argparse._SubParsersAction) -> None:
    models = subparsers.add_parser("models", help="trained model versions (the prediction service)")
    sub = models.add_subparsers(dest="models_command", required=True)

    ls = sub.add_parser("list", help="a study's model versions")
    ls.add_argument("--study", required=True)
    ls.set_defaults(func=cmd_list)

    act = sub.add_parser("activate", help="make a version the one /predict uses (no restart needed)")
    act.add_argument("--study", required=True)
    act.add_argument("--version", type=int, required=True)
    act.set_defaults(func=cmd_activate)

    fit = sub.add_parser("fit", help="fit a method on a study's training participants and register it")
    fit.add_argument("--study", required=True)
    fit.add_argument("--method", default="NeatNet", help="any registered method (see `tidysim models methods`)")
    fit.add_argument("--scenes", nargs="+", help="scenes to fit on (default: the study's real scenes)")
    fit.add_argument("--epochs", type=int, help="NeatNet epochs (default: the paper's 2000)")
    fit.add_argument("--test", type=int, default=8, help="participants held out of training (default 8)")
    fit.add_argument("--seed", type=int, default=0)
    fit.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a method setting (JSON value), e.g. --set k=1 for the kNN methods; for NeatNet any NeatNetConfig field",
    )
    fit.add_argument("--activate", action="store_true")
    fit.set_defaults(func=cmd_fit)

    reg = sub.add_parser("register", help="register a method file saved with model.methods.save_method")
    reg.add_argument("--study", required=True)
    reg.add_argument("file", type=Path)
    reg.add_argument("--activate", action="store_true")
    reg.set_defaults(func=cmd_register)

    sub.add_parser("methods", help="the registered method names").set_defaults(func=cmd_methods)


def _prepared():
    settings = get_settings()
    ensure_schema(settings)
    return settings


def cmd_list(args: argparse.Namespace) -> int:
    _prepared()
    with session_scope() as session:
        rows = model_registry.versions(session, crud.get_study(session, args.study))
        for row in rows:
            flag = "*" if row.active else " "
            print(f"{flag} v{row.version:<3} {row.method:24} scenes={','.join(row.scenes)}  {json.dumps(row.metrics)}")
        if not rows:
            print(f"study {args.study!r} has no model versions; fit one with `tidysim models fit --study {args.study}`")
    return 0


def cmd_activate(args: argparse.Namespace) -> int:
    _prepared()
    with session_scope() as session:
        row = model_registry.activate_version(session, crud.get_study(session, args.study), args.version)
        crud.audit(session, "cli", "activate_model", f"{args.study} v{row.version}")
    print(f"study {args.study!r}: v{row.version} ({row.method}) is active")
    return 0


def cmd_register(args: argparse.Namespace) -> int:
    settings = _prepared()
    with session_scope() as session:
        study = crud.get_study(session, args.study)
        row = model_registry.register_version(session, study, args.file, settings.data_dir / "models", activate=args.activate)
        crud.audit(session, "cli", "register_model", f"{args.study} v{row.version}")
    print(f"registered {row.method} as {args.study!r} v{row.version}" + (" (active)" if args.activate else ""))
    return 0


def cmd_methods(args: argparse.Namespace) -> int:
    print("\n".join(available_methods()))
    return 0


def method_settings(method_name: str, settings: list[str]) -> dict:
    """`--set NAME=VALUE` options: NeatNetConfig fields for NeatNet, else the method's own settings
    (its constructor's keyword arguments, e.g. k); values are JSON, else plain strings."""

    if method_name.startswith("NeatNet"):
        from model.train import masking_preset

        try:
            values = parse_config_settings(settings, "--set")
            masking_preset("real", False, False, values)  # the values themselves (a masking rate in [0, 1))
        except (ValueError, TypeError) as exc:
            raise crud.InvalidInput(("--set",), str(exc)) from None
        return values
    if method_name not in available_methods():
        raise crud.InvalidInput(("--method",), f"unknown method {method_name!r}; available: {', '.join(available_methods())}")
    known = sorted(n for n in inspect.signature(REGISTRY[method_name]).parameters if n not in ("seed", "word_vectors"))
    values = {}
    for setting in settings:
        name, sep, text = setting.partition("=")
        if not sep or name not in known:
            raise crud.InvalidInput(
                ("--set",),
                f"{setting!r}: {method_name} takes "
                + (f"NAME=VALUE with NAME one of {', '.join(known)}" if known else "no settings"),
            )
        try:
            values[name] = json.loads(text)
        except json.JSONDecodeError:
            values[name] = text
    return values


def fit_method(
    dataset,
    method_name: str,
    scene_ids: list[str],
    n_test: int,
    seed: int,
    epochs: int | None,
    work_dir: Path,
    overrides: dict | None = None,
):
    """Fit `method_name` on the training participants of a seeded split; returns (method, split).
    `overrides`: NeatNetConfig fields (e.g. lr) for NeatNet, the method's settings (e.g. k) otherwise."""

    from model.experiments.run import split_study

    available_methods()  # loads the registry
    study = split_study(dataset, n_test=n_test, seed=seed)
    kwargs: dict = {}
    if method_name.startswith("NeatNet"):
        kwargs = {
            "seed": seed,
            "out_dir": str(work_dir),
            "overrides": {**(overrides or {}), **({"epochs": epochs} if epochs else {})},
        }
    else:
        kwargs = {
            **({"seed": seed} if "seed" in inspect.signature(REGISTRY[method_name]).parameters else {}),
            **(overrides or {}),
        }
    try:
        method = get_method(method_name, **kwargs)
    except ValueError as exc:
        raise crud.InvalidInput(("--set",), str(exc)) from None
    method.fit(study.training(scene_ids))
    return method, study


def cmd_fit(args: argparse.Namespace) -> int:
    settings = _prepared()
    with session_scope() as session:
        dataset = datasets.export_study(session, args.study)
    scenes = args.scenes or [s.id for s in dataset.scenes if s.kind == "real"]
    unknown = sorted(set(scenes) - {s.id for s in dataset.scenes})
    if unknown:
        raise crud.InvalidInput(("--scenes",), f"not scenes of study {args.study!r}: {', '.join(unknown)}")
    with tempfile.TemporaryDirectory() as tmp:
        options = method_settings(args.method, args.set)
        method, study = fit_method(dataset, args.method, scenes, args.test, args.seed, args.epochs, Path(tmp), options)
        method_file = Path(tmp) / "method.pt"
        save_method(method, method_file)
        user_kl = getattr(getattr(method, "trained", None), "meta", {}).get("user_kl")  # NeatNet: model.train.user_kl_report
        metrics = {
            "train_participants": len(study.train_ids),
            "test_participants": study.test_ids,
            "seed": args.seed,
            **({"settings": options} if options else {}),
            **({"user_kl": user_kl} if user_kl else {}),
        }
        with session_scope() as session:
            row = model_registry.register_version(
                session,
                crud.get_study(session, args.study),
                method_file,
                settings.data_dir / "models",
                metrics=metrics,
                dataset_hash=dataset.content_hash(),
                activate=args.activate,
                scenes=scenes,
            )
            crud.audit(session, "cli", "fit_model", f"{args.study} v{row.version} {args.method}")
    print(
        f"fitted {args.method} on {scenes} ({len(study.train_ids)} training participants): "
        f"{args.study!r} v{row.version}" + (" (active)" if args.activate else "")
    )
    if user_kl:
        print_user_kl(user_kl)
    if trained := getattr(method, "trained", None):
        print_decoder(trained.config, options)
    return 0
