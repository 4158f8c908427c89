"""Command-line options generated from config dataclasses (as lerobot builds its CLI from its
configs): a field with `help` in its metadata becomes `--field-name` (or its `flag`); the
field's type gives the argparse type (`X | None` -> X, `list[X]` -> nargs="+"), a bool is a
switch (`--no-x` stores False). Options not given are left out, so the dataclass's defaults
stay the only defaults.

    add_options(parser, TrainConfig)
    run = config_from_args(TrainConfig, args, neatnet=...)
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def cli_fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    """(field, resolved type) of the fields that are options (those with `help`)."""
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls) if "help" in f.metadata]


def _without_none(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def add_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *, helps: dict[str, str] | None = None,
                flags: dict[str, str] | None = None) -> None:
    """One option per field of `cls` with `help` metadata; for a dataclass that is not the CLI's own
    (NeatNetConfig, EvalConfig) `helps` names the fields and gives their help, `flags` any flag
    other than --field-name."""
    hints = typing.get_type_hints(cls)
    fields = [(f, hints[f.name]) for f in dataclasses.fields(cls) if f.name in helps] if helps else cli_fields(cls)
    for f, tp in fields:
        flag = (flags or {}).get(f.name) or f.metadata.get("flag", "--" + f.name.replace("_", "-"))
        text = helps[f.name] if helps else f.metadata["help"]
        tp = _without_none(tp)
        if tp is bool:
            negative = flag.startswith("--no-")
            # `--no-x` switches a feature that the command line has on off; `--x` one it has off on
            parser.add_argument(flag, dest=f.name, action="store_false" if negative else "store_true", default=negative or None,
                                help=text)
            continue
        kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": text}
        if typing.get_origin(tp) in (list, tuple):
            kwargs.update(nargs="+", type=typing.get_args(tp)[0])
        else:
            kwargs["type"] = tp
        parser.add_argument(flag, **kwargs)


def given(cls: type, args: argparse.Namespace, *, helps: dict[str, str] | None = None) -> dict[str, Any]:
    """{field: value} of the options of `cls` given on the command line (`helps`: as for add_options)."""
    names = tuple(helps) if helps else tuple(f.name for f, _ in cli_fields(cls))
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


def config_from_args(cls: type[T], args: argparse.Namespace, *, helps: dict[str, str] | None = None, **values: Any) -> T:
    """`cls` from the given options, then `values` (fields the command computes)."""
    return cls(**{**given(cls, args, helps=helps), **values})
