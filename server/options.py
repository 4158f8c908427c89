"""Command-line options generated from config dataclasses (as lerobot builds its CLI from its
configs): a field with `help` in its metadata becomes `--field-name` (or its `flag`); the
field's type gives the argparse type (`X | None` -> X, `list[X]` -> nargs="+"), a bool is a
switch (`--no-x` stores False). An option's default is the field's, so the dataclass's defaults
are the only ones.

    add_options(parser, TrainConfig)
    run = config_from_args(TrainConfig, args, neatnet=...)
"""

from __future__ import annotations

import argparse
import builtins
import dataclasses
import functools
import sys
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


class _ModuleNames(dict[str, Any]):
    """A module's names for resolving its annotations; a name it imports for type checking only
    (e.g. a torch-backed config, which no option has as its type) resolves to Any."""

    def __missing__(self, name: str) -> Any:
        return getattr(builtins, name, Any)


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, localns=_ModuleNames(vars(sys.modules[cls.__module__])))


def field_type(cls: type, f: dataclasses.Field[Any]) -> Any:
    """A field's annotation, resolved in its class's module (`from __future__ import annotations`
    makes every annotation a string)."""
    return _type_hints(cls)[f.name]


def option_fields(cls: type, helps: dict[str, str] | None = None) -> list[dataclasses.Field[Any]]:
    """The fields that are options: those named in `helps`, else those with `help` metadata."""
    return [f for f in dataclasses.fields(cls) if (f.name in helps if helps else "help" in f.metadata)]


def _without_none(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def add_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    helps: dict[str, str] | None = None,
    flags: dict[str, str] | None = None,
) -> None:
    """One option per field of `cls` with `help` metadata; for a dataclass that is not the CLI's own
    (NeatNetConfig, EvalConfig) `helps` names the fields and gives their help, `flags` any flag
    other than --field-name."""
    for f in option_fields(cls, helps):
        flag = (flags or {}).get(f.name) or f.metadata.get("flag", "--" + f.name.replace("_", "-"))
        text = helps[f.name] if helps else f.metadata["help"]
        tp = _without_none(field_type(cls, f))
        if tp is bool:
            negative = flag.startswith("--no-")
            # `--no-x` switches a feature that the command line has on off; `--x` one it has off on
            parser.add_argument(
                flag, dest=f.name, action="store_false" if negative else "store_true", default=negative or None, help=text
            )
            continue
        default = None if f.default is dataclasses.MISSING else f.default
        kwargs: dict[str, Any] = {"dest": f.name, "default": default, "help": text}
        if typing.get_origin(tp) in (list, tuple):
            kwargs.update(nargs="+", type=typing.get_args(tp)[0])
        else:
            kwargs["type"] = tp
        parser.add_argument(flag, **kwargs)


def given(cls: type, args: argparse.Namespace, *, helps: dict[str, str] | None = None) -> dict[str, Any]:
    """{field: value} of the options of `cls` that have a value, given or the field's default
    (`helps`: as for add_options)."""
    return {f.name: getattr(args, f.name) for f in option_fields(cls, helps) if getattr(args, f.name, None) is not None}


def config_from_args(cls: type[T], args: argparse.Namespace, *, helps: dict[str, str] | None = None, **values: Any) -> T:
    """`cls` from its options' values, then `values` (fields the command computes)."""
    return cls(**{**given(cls, args, helps=helps), **values})
