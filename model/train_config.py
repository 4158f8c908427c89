"""One training run's settings (`model.train.train`). Importing this module does not import
torch: `tidysim train` generates its options from these fields (their `help` metadata is what
the command shows; fields without it are for callers only)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from model.neatnet import NeatNetConfig


def _help(text: str) -> dict[str, str]:
    return {"help": text}


@dataclass
class TrainConfig:
    """One training run. Fields without `help` are for callers only (no CLI option)."""

    neatnet: NeatNetConfig | None = None  # None: the paper's preset for the scenes' kind
    scenes: list[str] | None = field(
        default=None, metadata=_help("scenes to train on (default: all of the study's; commas also separate)")
    )
    train_ids: list[str] | None = None  # default: the training users of split_participants(dataset, n_test, seed)
    n_test: int = field(default=8, metadata=_help("participants held out of training (default 8, the paper's)"))
    seed: int = field(default=0, metadata=_help("split, initialisation and augmentation (default 0)"))
    epochs: int | None = field(
        default=None, metadata=_help("epochs (default: the paper's 2000; with --resume: train up to this many)")
    )
    out_dir: Path | None = field(
        default=None, metadata={"flag": "--out", "help": "output folder (default results/runs/neatnet-<study>-seed<seed>)"}
    )
    resume: Path | None = field(
        default=None, metadata=_help("checkpoint to continue from (same dataset; its config and split are kept)")
    )
    checkpoint_every: int = field(default=100, metadata=_help("epochs between checkpoints (default 100)"))
    metrics_every: int = field(
        default=1,
        metadata=_help("epochs between metrics.jsonl lines, each written through to the file at once (default 1: every epoch)"),
    )
    embeddings: str | None = field(default=None, metadata=_help("word vectors (default: Settings.embeddings, GloVe 6B 50-d)"))
    device: str | None = field(default=None, metadata=_help("cpu or cuda (default: cuda when available)"))
    threads: int | None = field(
        default=1, metadata=_help("CPU threads while training (default 1: fastest for these tiny graphs)")
    )
    progress: bool = field(default=False, metadata={"flag": "--no-progress", "help": "no progress bar"})
    source: str | None = None  # where the data came from (stored in the checkpoint's meta)

    def __post_init__(self) -> None:
        if self.metrics_every < 1:
            raise ValueError(f"metrics_every must be at least 1 (got {self.metrics_every})")
