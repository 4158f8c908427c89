"""Training NeatNet on a dataset: one `TrainConfig` in, a `TrainResult` out.

    result = train(dataset, TrainConfig(scenes=["dining"], seed=0, out_dir=Path("runs/dining")))
    result.model  # a model.checkpoint.TrainedNeatNet

`train` reads top to bottom: the run's scenes, split and network config (or a checkpoint's, when
resuming), the word vectors, the normalisation and tensors, then the epochs (`model.trainer`)
with metrics.jsonl rows and periodic checkpoints. `TrainConfig` is in model/train_config.py
(no torch import: `tidysim train`'s options are generated from it).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import torch
from tqdm import tqdm

from model import embeddings
from model.checkpoint import CHECKPOINT_NAME, METRICS_NAME, TrainedNeatNet, WordVectorStore, default_device
from model.data import (
    Example,
    Normaliser,
    ObjectIndex,
    Split,
    arrangement_counts,
    build_training_tensors,
    known_instance,
    object_key,
    own_scenes,
    pack_scenes,
    split_participants,
    training_positions,
)
from model.evaluation import participant_examples
from model.neatnet import NeatNetConfig, SceneKind
from model.provenance import code_version
from model.train_config import TrainConfig
from model.trainer import Trainer
from sim_scenes.dataset import Dataset
from sim_scenes.schema import Scene, SceneObject


@dataclass
class TrainResult:
    model: TrainedNeatNet
    history: list[dict[str, float]]
    split: Split
    checkpoint: Path | None
    seconds: float
    steps: int


def preset_for_scenes(
    scenes: Sequence[Scene],
    *,
    arrangements: Mapping[str, int] | None = None,
    node_masking: bool = False,
    scene_masking: bool = False,
    **overrides: Any,
) -> NeatNetConfig:
    """The paper's preset: abstract when every scene is abstract, else real (see `masking_preset`);
    `arrangements` (scene id -> training arrangements) picks the context for own-scene studies."""
    kind: SceneKind = "abstract" if all(s.kind == "abstract" for s in scenes) else "real"
    return masking_preset(kind, node_masking, scene_masking, overrides, arrangements)


MASKING_RATES = ("node_masking", "scene_masking")
# Where each participant arranged a scene of their own (a sorting study), the paper's decoder has
# no one to compare a user with: its user vector collapses and it places by name alone (an outside
# sorting study: 38.4% at the right place, NeatNet-No-Prefs' figure; with the context 66-87% on
# benchmarks/bench_context.py's, by word vectors). There the decoder conditions on
# the observed objects, names in parts (docs/model.md, "What the robot sees"); --set overrides it.
OWN_SCENES = {"observed_input": True, "word_parts": True}
# ...and trains for fewer epochs than the paper's 2000: the context's heads learn the training
# participants' nouns, and longer training fits those instead of new people (bench_context.py,
# all-mpnet-base-v2, right place: 100 / 150 / 300 epochs 83.3% / 83.2% / 81.7% over the studies
# measured, 600 epochs 78% against 86.9% on seed 0). --epochs or --set epochs overrides it.
OWN_SCENE_EPOCHS = 150


def masking_preset(
    kind: SceneKind,
    node_masking: bool,
    scene_masking: bool,
    overrides: dict[str, Any],
    arrangements: Mapping[str, int] | None = None,
) -> NeatNetConfig:
    """`NeatNetConfig.preset(kind)` with any config field in `overrides`. The masking fields may
    come either as the preset switches (`node_masking=True`: the new-object preset, rate 0.1) or as
    rates among the overrides (`node_masking=0.05`, as `--set node_masking=0.05` gives): a positive
    rate selects that preset (lr, batch size, no latent fit) with this rate; the other overrides
    win over the preset's values. With `arrangements` of an own-scene study (`own_scenes`), the
    context (OWN_SCENES) unless the overrides set observed_input, and with the context
    OWN_SCENE_EPOCHS unless they set epochs. Raises ValueError for a rate that is not a number in
    [0, 1)."""
    own = bool(arrangements and own_scenes(arrangements))
    overrides = {**(OWN_SCENES if own and "observed_input" not in overrides else {}), **overrides}
    if own and overrides.get("observed_input"):
        overrides = {"epochs": OWN_SCENE_EPOCHS, **overrides}
    rates: dict[str, float] = {}
    for name in MASKING_RATES:
        if name in overrides:
            rate = overrides.pop(name)
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 <= rate < 1:
                raise ValueError(f"{name} is a masking rate, a number from 0 up to (not including) 1; got {rate!r}")
            rates[name] = float(rate)
    config = NeatNetConfig.preset(
        kind,
        node_masking=bool(node_masking or rates.get("node_masking", 0.0) > 0),
        scene_masking=bool(scene_masking or rates.get("scene_masking", 0.0) > 0),
        **overrides,
    )
    return config.replace(**rates)


def dataset_objects(scenes: Sequence[Scene]) -> list[tuple[Scene, SceneObject]]:
    return [(s, o) for s in scenes for o in s.objects]


NOISE_USERS = 256  # training users whose examples estimate NeatNetConfig.example_noise
USER_KL_THRESHOLD = 0.05  # nats: a latent dimension whose mean KL is below this carries (almost) nothing


def user_kl(trained: TrainedNeatNet, users: Sequence[Sequence[Example]]) -> list[float]:
    """Per latent dimension, the mean over `users` of KL(q(u | their examples) || N(0, 1)) in nats:
    how much the user vector tells apart. ~0 in every dimension: the encoder says the same for
    everyone (a collapsed posterior) and the decoder places by the objects' names alone."""
    users = [examples for examples in users if examples]
    if not users:
        return []
    c = trained.config
    scenes = {ex.scene.id: ex.scene for examples in users for ex in examples}
    index = ObjectIndex.build([(s, o) for s in scenes.values() for o in s.objects], trained.words, c.word_dim, c.feature_dim)
    instances = [
        known_instance(u, ex.scene, ex.placements, index, trained.normaliser, c.position_size)
        for u, examples in enumerate(users)
        for ex in examples
    ]
    graphs = pack_scenes(instances, len(users), c.position_size).to(trained.device)
    model = trained.model
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            mu, logvar = model.user_vectors(index.table(trained.device), graphs)
    finally:
        model.train(was_training)
    kl = 0.5 * (mu.pow(2) + logvar.exp() - logvar - 1)  # [U, L]
    return [round(float(v), 6) for v in kl.mean(dim=0)]


def user_kl_report(per_dimension: list[float], threshold: float = USER_KL_THRESHOLD, observed_input: bool = False) -> dict:
    """What `train` stores in the checkpoint's meta as `user_kl` (and `tidysim train` / `models
    fit` / the dashboard show): the per-dimension KL, whether every dimension is below
    `threshold` (the user vector carries nothing) and, if so, a warning saying what to do."""
    collapsed = bool(per_dimension) and all(v < threshold for v in per_dimension)
    warning = None
    if collapsed:
        figures = ", ".join(f"{v:.3f}" for v in per_dimension)
        said = f"the user vector carries nothing: every latent dimension's KL is below {threshold:g} nats ({figures}), "
        if observed_input:
            warning = said + (
                "so a user's other scenes add nothing: NeatNet places from the objects observed in the target scene "
                "and the names. For a user vector, give each participant more scenes or lower the KL weight "
                "(e.g. --set beta=0.001)"
            )
        else:
            warning = said + (
                "so NeatNet ignores a user's examples and places objects by their names alone. Give each participant "
                "more scenes, lower the KL weight (e.g. --set beta=0.001), or, to complete partly arranged tables, let "
                "the decoder see the observed objects (--set observed_input=true --set word_parts=true)"
            )
    return {"per_dimension": list(per_dimension), "threshold": threshold, "collapsed": collapsed, "warning": warning}


def train(dataset: Dataset, run: TrainConfig) -> TrainResult:
    """Train NeatNet on `dataset`'s submitted arrangements of `run.scenes` by `run.train_ids`.
    With `out_dir`: metrics.jsonl (a row every `metrics_every` epochs and the last) and checkpoint.pt (every `checkpoint_every`
    epochs and at the end). `resume`: a checkpoint to continue from (its config, split,
    normalisation and RNG state win; `epochs` may extend the run) - the result equals an
    uninterrupted run. `threads`: CPU threads while training (graphs of ~10 nodes: one thread is
    fastest; None leaves torch's setting); restored afterwards."""
    started = time.perf_counter()
    device = torch.device(run.device) if run.device is not None else default_device()
    resumed = TrainedNeatNet.read_checkpoint(run.resume) if run.resume else None
    seed = run.seed
    config: NeatNetConfig | None  # None: the preset for the scenes, below
    if resumed is not None:
        config = NeatNetConfig.from_dict(resumed["config"])
        scene_ids = list(resumed["meta"]["scenes"])
        split = Split.from_dict(resumed["meta"]["split"])
        seed = resumed["meta"].get("seed", seed)
        if resumed["meta"].get("dataset_hash") != dataset.content_hash():
            raise ValueError(f"{run.resume}: checkpoint was trained on another dataset (hash differs)")
    else:
        config = run.neatnet
        scene_ids = list(run.scenes) if run.scenes else list(dataset.study.scenes)
        unknown = sorted(set(scene_ids) - {s.id for s in dataset.scenes})
        if unknown:
            raise ValueError(
                f"scenes not in the dataset: {', '.join(unknown)} (it has {', '.join(s.id for s in dataset.scenes)})"
            )
        eligible = split_participants(dataset, n_test=run.n_test, seed=seed, scenes=scene_ids)
        train_ids = run.train_ids
        split = (
            eligible
            if train_ids is None
            else Split(sorted(train_ids), sorted(set(eligible.train + eligible.test) - set(train_ids)), seed)
        )
    scene_defs = [dataset.scene(s) for s in scene_ids]
    arrangements = arrangement_counts(dataset, split.train, scene_ids)
    config = config or preset_for_scenes(scene_defs, arrangements=arrangements)
    if run.epochs is not None:
        config = config.replace(epochs=run.epochs)

    if resumed is not None:
        words = WordVectorStore.from_dict(resumed["embeddings"])
    else:
        words = WordVectorStore(run.embeddings or embeddings.SETTINGS.source, parts=config.word_parts)
        real = [(o.name, object_key(s, o)) for s, o in dataset_objects(scene_defs) if s.kind == "real"]
        if real:
            words(real)  # embed every real object of these scenes now: OOV fails before training
            config = config.replace(word_dim=words.dim())

    normaliser = (
        Normaliser.from_dict(resumed["normaliser"])
        if resumed is not None
        else Normaliser.fit(
            training_positions(dataset, split.train, scene_ids),
            {s.id: s.surface for s in scene_defs},
            arrangements,
        )
    )
    index = ObjectIndex.build(dataset_objects(scene_defs), words, config.word_dim, config.feature_dim)
    data = build_training_tensors(
        dataset, split.train, scene_ids, normaliser, index, config.position_size, config.noise_for_scene
    )
    if resumed is None and config.normalise_features:  # over the objects the training data holds
        statistics = index.feature_statistics(torch.unique(data.node_object[data.present]).numpy())
        config = config.replace(**(statistics or {}))

    previous_threads = torch.get_num_threads()
    if run.threads is not None and device.type == "cpu":
        torch.set_num_threads(run.threads)
    try:
        torch.manual_seed(seed)
        trainer = Trainer(data, index.table(), config, device)
        if resumed is not None:
            trainer.model.load_state_dict(resumed["model"])
            trainer.load_state(resumed["training"])
        meta = {
            "dataset_hash": dataset.content_hash(),
            "study": dataset.study.name,
            "source": run.source or f"study {dataset.study.name}",
            "scenes": scene_ids,
            "split": split.to_dict(),
            "code_version": code_version(),
            "torch_version": str(torch.__version__),
            "seed": seed,
            "device": str(device),
            "epoch": trainer.epoch,
        }
        trained = TrainedNeatNet(trainer.model, normaliser, words, meta)
        training_users = [participant_examples(dataset, pid, scene_ids) for pid in split.train]

        def kl_report() -> dict:  # the trained users encoded once, after the last epoch
            return user_kl_report(user_kl(trained, training_users), observed_input=config.observed_input)

        checkpoint = run_epochs(
            trainer,
            trained,
            config,
            run.out_dir,
            resumed is not None,
            run.progress,
            run.checkpoint_every,
            run.metrics_every,
            kl_report,
        )
        trainer.model.eval()
        if "user_kl" not in meta:  # a finished checkpoint picked up (no epoch left to run)
            meta["user_kl"] = kl_report()
            if checkpoint:
                trained.save(checkpoint, trainer.state())
        if config.latent_fit_steps > 0 and config.example_shrinkage and trainer.model.config.example_noise is None:
            # the training users' examples as the model saw them (held-out objects dropped); a
            # median needs no more than a few hundred, and the fit's cost grows with them
            users = training_users[:NOISE_USERS]
            noise = trained.estimate_example_noise([examples for examples in users if examples])
            trainer.model.config = trainer.model.config.replace(example_noise=noise)
            if checkpoint:
                trained.save(checkpoint, trainer.state())
    finally:
        torch.set_num_threads(previous_threads)
    meta["epoch"] = trainer.epoch
    return TrainResult(trained, trainer.history, split, checkpoint, time.perf_counter() - started, trainer.steps)


def run_epochs(
    trainer: Trainer,
    trained: TrainedNeatNet,
    config: NeatNetConfig,
    out: Path | None,
    resumed: bool,
    progress: bool,
    checkpoint_every: int,
    metrics_every: int = 1,
    final_report: Callable[[], dict] | None = None,
) -> Path | None:
    """Epochs until config.epochs: a metrics.jsonl row every `metrics_every` epochs (flushed, so a
    running training can be followed), progress bar (loss, lr), periodic checkpoints. After the
    last epoch `final_report()` (the user vector's KL, `user_kl_report`) goes into the meta as
    `user_kl` and its `per_dimension` into the last metrics row as `user_kl`."""
    out = Path(out) if out is not None else None
    checkpoint = out / CHECKPOINT_NAME if out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    metrics = (out / METRICS_NAME).open("a" if resumed else "w") if out else None

    def save(checkpoint: Path) -> None:
        trained.meta["epoch"] = trainer.epoch
        trained.save(checkpoint, trainer.state())

    bar = None
    if progress:
        bar = tqdm(total=config.epochs, initial=trainer.epoch, unit="epoch", dynamic_ncols=True, desc="NeatNet")
    started = time.perf_counter()
    try:
        while trainer.epoch < config.epochs:
            row = trainer.run_epoch()
            if final_report is not None and trainer.epoch == config.epochs and math.isfinite(row["loss"]):
                trained.meta["user_kl"] = final_report()
                row = {**row, "user_kl": trained.meta["user_kl"]["per_dimension"]}
            if metrics and (trainer.epoch % metrics_every == 0 or trainer.epoch == config.epochs):
                metrics.write(json.dumps({**row, "seconds": round(time.perf_counter() - started, 3)}) + "\n")
                metrics.flush()
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.3g}", refresh=False)
                bar.update(1)
            if not math.isfinite(row["loss"]):
                raise FloatingPointError(f"loss became {row['loss']} at epoch {row['epoch']}; lower the learning rate")
            if checkpoint and trainer.epoch % checkpoint_every == 0 and trainer.epoch < config.epochs:
                save(checkpoint)
    finally:
        if bar is not None:
            bar.close()
        if metrics:
            metrics.close()
    if checkpoint:
        save(checkpoint)
    return checkpoint
