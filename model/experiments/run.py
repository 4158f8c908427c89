"""`run_evaluation`: split, run the four experiments, write results/<run>/ (JSON, Markdown, PNG)."""

from __future__ import annotations

import hashlib
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from model.data import split_participants
from model.experiments.data import GroundTruth, StudyData, mark_held_out
from model.experiments.report import write_report
from model.experiments.tasks import EvalConfig, Evaluation
from model.provenance import code_version
from sim_scenes.dataset import Dataset


def split_study(dataset: Dataset, n_test: int = 8, seed: int = 0) -> StudyData:
    """NeatNet's seeded participant split (model.data.split_participants; paper: 67 / 8 of 75)."""

    split = split_participants(dataset, n_test=n_test, seed=seed)
    return StudyData(dataset, list(split.train), list(split.test))


def _sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def run_evaluation(
    dataset: Dataset,
    truth: GroundTruth | None = None,
    config: EvalConfig | None = None,
    n_test: int = 8,
    out_dir: Path | None = None,
    provenance: dict[str, Any] | None = None,
    unseen: dict[str, list[str]] | None = None,
) -> Evaluation:
    """`unseen`: objects to treat as held out (besides those the scene definitions mark)."""
    config = config or EvalConfig()
    if out_dir is not None:
        config.out_dir = out_dir
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    version = code_version()  # at the start: the tree may change while a long run trains
    start = time.perf_counter()
    evaluation = Evaluation(split_study(mark_held_out(dataset, unseen or {}), n_test, config.seed), truth, config)
    evaluation.run()
    if out_dir is not None:
        epochs = config.epochs if config.epochs is not None else "paper default (2000)"
        write_report(
            evaluation,
            out_dir,
            {
                **(provenance or {}),
                "dataset_hash": dataset.content_hash(),
                "study": dataset.study.name,
                "seed": config.seed,
                "epochs": epochs if config.with_neatnet else "n/a (no NeatNet)",
                "started_at": started,
                "wall_time_s": round(time.perf_counter() - start, 1),
                "neatnet_overrides": config.neatnet_overrides,
                "unseen": unseen or {},
                "checkpoint_sha256": {tag: _sha256(Path(p)) for tag, p in evaluation.checkpoints.items()},
                "code_version": version,
            },
        )
    return evaluation
