"""`tidysim train`'s options come from the config dataclasses: every option field has its flag,
options not given leave the dataclass default, and the NeatNetConfig options' declared types are
the config's own."""

from __future__ import annotations

import argparse
import dataclasses
import typing
from pathlib import Path

from model.neatnet import NeatNetConfig
from model.train_config import TrainConfig
from server.options import add_options, config_from_args, option_fields
from server.train_commands import NEATNET_OPTIONS


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_options(p, TrainConfig)
    return p


def test_every_option_field_has_its_flag_and_the_others_none() -> None:
    flags = {a.dest: a.option_strings[0] for a in parser()._actions if a.option_strings and a.dest != "help"}
    expected = {
        f.name: f.metadata.get("flag", "--" + f.name.replace("_", "-"))
        for f in dataclasses.fields(TrainConfig)
        if "help" in f.metadata
    }
    assert flags == expected
    run_flags = {"--scenes", "--n-test", "--seed", "--epochs", "--out", "--resume", "--embeddings", "--threads", "--no-progress"}
    assert run_flags <= set(flags.values())
    assert not {"neatnet", "train_ids", "source"} & set(flags)


def test_options_not_given_keep_the_dataclass_defaults() -> None:
    assert config_from_args(TrainConfig, parser().parse_args([])) == TrainConfig(progress=True)  # the CLI shows a bar
    run = config_from_args(
        TrainConfig,
        parser().parse_args(
            ["--scenes", "dining", "office", "--n-test", "3", "--out", "runs/x", "--threads", "2", "--no-progress"]
        ),
    )
    assert run == TrainConfig(scenes=["dining", "office"], n_test=3, out_dir=Path("runs/x"), threads=2, progress=False)
    assert [f.name for f in option_fields(TrainConfig, {"seed": ""})] == ["seed"]


def test_neatnet_options_have_the_config_fields_types() -> None:
    hints = typing.get_type_hints(NeatNetConfig)
    assert {name: hints[name] for name in NEATNET_OPTIONS} == {name: kind for name, (kind, _) in NEATNET_OPTIONS.items()}
