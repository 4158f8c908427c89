"""Training NeatNet, self-describing checkpoints, and inference from example arrangements.

    result = train_neatnet(dataset, config, scenes=["dining"], seed=0, out_dir="runs/dining")
    trained = TrainedNeatNet.from_checkpoint("runs/dining/checkpoint.pt")
    poses = predict_positions(trained, [Example(scene, placements)], [Target(scene)])

Checkpoints are `torch.save`d plain dicts of tensors / numbers / strings and are read with
`torch.load(weights_only=True)` only. They hold the config, weights, optimiser / scheduler / RNG
state (so training resumes bit-identically), the normalisation, the embedding source and the word
vector of every real object of the trained scenes (inference needs no embedding file for them),
the dataset hash, the participant split, the scenes and the code version.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from model.data import (
    Example, Normaliser, ObjectIndex, Pose, SceneInstance, Split, Target, TrainingTensors, build_training_tensors,
    object_key, pack_scenes, placement_position, split_participants, training_positions,
)
from model.neatnet import NeatNet, NeatNetConfig, ObjectTable, SceneGraphs, yaw_from_output
from sim_scenes.dataset import Dataset
from sim_scenes.schema import Scene

CHECKPOINT_FORMAT = "tidysim-neatnet"
CHECKPOINT_VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
METRICS_NAME = "metrics.jsonl"


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def code_version() -> str:
    """git commit of the code (with '+dirty' when model/ has local changes), else the package version."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "model"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        from importlib.metadata import PackageNotFoundError, version

        try:
            return "tidysim " + version("tidysim")
        except PackageNotFoundError:
            return "unknown"


class WordVectorStore:
    """Word vectors by object name: those stored with the model first, then the configured source."""

    def __init__(self, source: str, vectors: dict[str, np.ndarray] | None = None):
        self.source = source
        self.vectors: dict[str, np.ndarray] = dict(vectors or {})

    def __call__(self, names: Sequence[tuple[str, str]]) -> dict[str, np.ndarray]:
        missing = [(n, ref) for n, ref in names if n not in self.vectors]
        if missing:
            from model.embeddings import embed_names

            self.vectors.update(embed_names(missing, self.source))
        return {n: self.vectors[n] for n, _ in names}

    def dim(self) -> int | None:
        return next((len(v) for v in self.vectors.values()), None)

    def to_dict(self) -> dict:
        names = sorted(self.vectors)
        tensor = torch.tensor(np.stack([self.vectors[n] for n in names]) if names else np.zeros((0, 0)), dtype=torch.float32)
        return {"source": self.source, "names": names, "vectors": tensor}

    @classmethod
    def from_dict(cls, d: dict) -> WordVectorStore:
        return cls(d["source"], {n: d["vectors"][i].numpy() for i, n in enumerate(d["names"])})


@dataclass
class TrainedNeatNet:
    """A trained network plus everything needed to use it on scenes and names."""

    model: NeatNet
    normaliser: Normaliser
    words: WordVectorStore
    meta: dict[str, Any] = field(default_factory=dict)  # dataset_hash, study, scenes, split, code_version, epoch

    @property
    def config(self) -> NeatNetConfig:
        return self.model.config

    @property
    def split(self) -> Split | None:
        return Split.from_dict(self.meta["split"]) if "split" in self.meta else None

    def save(self, path: str | Path, training_state: dict | None = None) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "normaliser": self.normaliser.to_dict(),
            "embeddings": self.words.to_dict(),
            "meta": self.meta,
            "training": training_state or {},
        }
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(payload, tmp)
        tmp.replace(path)  # atomic: a crash never leaves a half-written checkpoint
        return path

    @staticmethod
    def read_checkpoint(path: str | Path) -> dict:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        if payload.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not a NeatNet checkpoint (format {payload.get('format')!r})")
        if payload.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{path}: checkpoint version {payload.get('version')} unsupported (expected {CHECKPOINT_VERSION})")
        return payload

    @classmethod
    def from_payload(cls, payload: dict, device: torch.device | str | None = None) -> TrainedNeatNet:
        model = NeatNet(NeatNetConfig.from_dict(payload["config"]))
        model.load_state_dict(payload["model"])
        model.to(device or default_device()).eval()
        return cls(model, Normaliser.from_dict(payload["normaliser"]), WordVectorStore.from_dict(payload["embeddings"]), payload["meta"])

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: torch.device | str | None = None) -> TrainedNeatNet:
        return cls.from_payload(cls.read_checkpoint(path), device)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def user_vector(self, examples: Sequence[Example]) -> np.ndarray:
        """Posterior mean u [latent_dim] of one user from their example arrangements."""
        return self.user_vectors([examples])[0]

    def user_vectors(self, users: Sequence[Sequence[Example]]) -> np.ndarray:
        """[U, latent_dim] posterior means, one forward pass for all users."""
        index, encoder, _ = self._pack([(ex, []) for ex in users])
        self.model.eval()
        with torch.no_grad():
            mu, _ = self.model.user_vectors(index.table(self.device), encoder.to(self.device))
        return mu.cpu().numpy()

    def _pack(self, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]]) -> tuple[ObjectIndex, SceneGraphs, SceneGraphs]:
        objects = [(ex.scene, o) for examples, _ in queries for ex in examples for o in ex.scene.objects]
        objects += [(t.scene, o) for _, targets in queries for t in targets for o in t.objects()]
        c = self.config
        index = ObjectIndex.build(objects, self.words, c.word_dim, c.feature_dim)
        enc: list[SceneInstance] = []
        dec: list[SceneInstance] = []
        for u, (examples, targets) in enumerate(queries):
            for ex in examples:
                known = placement_position(ex.scene.id, ex.placements, self.normaliser, c.predict_yaw)
                objs = [o for o in ex.scene.objects if o.id in known]
                enc.append(SceneInstance(
                    u, [index.rows[object_key(ex.scene, o)] for o in objs],
                    np.stack([known[o.id] for o in objs]) if objs else np.zeros((0, c.position_size), np.float32),
                    np.ones(len(objs), bool),
                ))
            for t in targets:
                objs = t.objects()
                dec.append(SceneInstance(u, [index.rows[object_key(t.scene, o)] for o in objs],
                                         np.zeros((len(objs), c.position_size), np.float32), np.zeros(len(objs), bool)))
        n = len(queries)
        return index, pack_scenes(enc, n, c.position_size), pack_scenes(dec, n, c.position_size)

    def predict_batch(
        self, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]], *, zero_u: bool = False
    ) -> list[list[dict[str, Pose]]]:
        for u, (examples, _) in enumerate(queries):
            if not zero_u and not any(any(p.placed for p in ex.placements) for ex in examples):
                raise ValueError(f"query {u}: no placed object in the examples; NeatNet needs at least one (or zero_u=True)")
        index, encoder, decoder = self._pack(queries)
        table, encoder, decoder = index.table(self.device), encoder.to(self.device), decoder.to(self.device)
        self.model.eval()
        with torch.no_grad():
            mu, _ = self.model.user_vectors(table, encoder)  # [U, L]
            u = torch.zeros_like(mu) if zero_u else mu
            s = self.model.node_semantics(table, decoder.node_object)
            pred = self.model.decode(s, decoder.present, u[decoder.scene_user]).cpu().numpy()  # [T, N, P]
        yaw = yaw_from_output(torch.from_numpy(pred)).numpy() if self.config.predict_yaw else np.zeros(pred.shape[:2])
        out: list[list[dict[str, Pose]]] = []
        k = 0
        for _, targets in queries:
            per_user = []
            for t in targets:
                objs = t.objects()
                xy = self.normaliser.denormalise(t.scene.id, pred[k, : len(objs), :2])
                per_user.append({o.id: Pose(float(xy[i, 0]), float(xy[i, 1]), float(yaw[k, i])) for i, o in enumerate(objs)})
                k += 1
            out.append(per_user)
        return out


def predict_positions(trained: TrainedNeatNet, examples: Sequence[Example], targets: Sequence[Target], *, zero_u: bool = False) -> list[dict[str, Pose]]:
    """One user's example arrangements -> one {object id: Pose} per target (see docs/model.md)."""
    return trained.predict_batch([(examples, targets)], zero_u=zero_u)[0]


def predict_positions_batch(
    trained: TrainedNeatNet, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]], *, zero_u: bool = False
) -> list[list[dict[str, Pose]]]:
    """Several users at once (one forward pass); same result as one at a time."""
    return trained.predict_batch(queries, zero_u=zero_u)


# --- training ---------------------------------------------------------------------------------


@dataclass
class TrainResult:
    model: TrainedNeatNet
    history: list[dict[str, float]]
    split: Split
    checkpoint: Path | None
    seconds: float
    steps: int


def preset_for_scenes(scenes: Sequence[Scene], **overrides) -> NeatNetConfig:
    """The paper's preset: abstract when every scene is abstract, else real."""
    kind = "abstract" if all(s.kind == "abstract" for s in scenes) else "real"
    return NeatNetConfig.preset(kind, **overrides)


def augment(
    pos: torch.Tensor, present: torch.Tensor, noise_std: torch.Tensor, config: NeatNetConfig, scenes_per_user: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-time encoder input: Gaussian noise on (x, y) [S, N, P] and the visible mask [S, N]
    after node masking and scene masking (each user keeps at least one visible scene)."""
    noise = torch.randn_like(pos[..., :2]) * noise_std.view(-1, 1, 1)  # [S, N, 2]
    noisy = torch.cat([pos[..., :2] + noise, pos[..., 2:]], dim=2)
    visible = present
    if config.node_masking > 0:
        visible = visible & (torch.rand(present.shape, device=present.device) >= config.node_masking)
    if config.scene_masking > 0:
        k = scenes_per_user
        exists = present.view(-1, k, present.shape[1]).any(dim=2)  # [B, K]
        score = torch.rand(exists.shape, device=present.device).masked_fill(~exists, -1.0)
        hidden = (score < config.scene_masking) & exists
        keep = torch.nn.functional.one_hot(score.argmax(dim=1), k).bool()  # best-scored scene survives
        visible = visible & ~(hidden & ~keep).view(-1, 1).expand_as(visible)
    return noisy, visible


class Trainer:
    """The optimisation loop of one run; state round-trips through checkpoints."""

    def __init__(self, data: TrainingTensors, objects: ObjectTable, config: NeatNetConfig, device: torch.device):
        self.data, self.objects, self.config, self.device = data.to(device), objects.to(device), config, device
        self.model = NeatNet(config).to(device)
        self.optimizer = torch.optim.SGD(self.model.parameters(), lr=config.lr, momentum=config.momentum)
        self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.optimizer, mode="min", factor=config.lr_factor, patience=config.lr_patience, cooldown=config.lr_cooldown
        )
        self.epoch = 0
        self.steps = 0
        self.history: list[dict[str, float]] = []
        self._noise = data.noise_std.to(device)

    def state(self) -> dict:
        return {
            "epoch": self.epoch, "steps": self.steps, "history": self.history,
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "rng_state": torch.get_rng_state(),
        }

    def load_state(self, state: dict) -> None:
        self.epoch, self.steps, self.history = state["epoch"], state["steps"], list(state["history"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng_state"])

    def run_epoch(self) -> dict[str, float]:
        model, data, c = self.model, self.data, self.config
        model.train()
        k = len(data.scene_ids)
        order = torch.randperm(data.num_users).to(self.device)
        total = torch.zeros(3, device=self.device)
        batches = 0
        for start in range(0, data.num_users, c.batch_users):
            users = order[start : start + c.batch_users]
            node_object, pos, present, scene_user = data.batch(users)
            noisy, visible = augment(pos, present, self._noise.repeat(users.shape[0]), c, k)
            graphs = SceneGraphs(node_object, noisy, present, visible, scene_user, users.shape[0])
            _, loss = model(self.objects, graphs, pos)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            recon, kl = model.last_terms
            total += torch.stack([loss.detach(), recon.detach(), kl.detach()])
            batches += 1
        self.steps += batches
        self.epoch += 1
        loss, recon, kl = (total / batches).tolist()  # the only host sync of the epoch
        self.scheduler.step(loss)
        row = {"epoch": self.epoch, "loss": loss, "recon": recon, "kl": kl, "lr": self.optimizer.param_groups[0]["lr"]}
        self.history.append(row)
        return row


def _dataset_objects(scenes: Sequence[Scene]) -> list:
    return [(s, o) for s in scenes for o in s.objects]


def train_neatnet(
    dataset: Dataset,
    config: NeatNetConfig | None = None,
    *,
    scenes: Sequence[str] | None = None,
    train_ids: Sequence[str] | None = None,
    seed: int = 0,
    out_dir: str | Path | None = None,
    progress: bool = False,
    resume: str | Path | None = None,
    embeddings: str | None = None,
    device: torch.device | str | None = None,
    checkpoint_every: int = 100,
    epochs: int | None = None,
) -> TrainResult:
    """Train NeatNet on `dataset`'s submitted arrangements of `scenes` by `train_ids` (default:
    the seeded split's training users). With `out_dir`: metrics.jsonl (one row per epoch) and
    checkpoint.pt (every `checkpoint_every` epochs and at the end). `resume`: a checkpoint to
    continue from (its config, split and normalisation win; `epochs` may extend the run)."""
    started = time.perf_counter()
    device = torch.device(device) if device is not None else default_device()
    resumed = TrainedNeatNet.read_checkpoint(resume) if resume else None
    if resumed is not None:
        config = NeatNetConfig.from_dict(resumed["config"])
        scene_ids = list(resumed["meta"]["scenes"])
        split = Split.from_dict(resumed["meta"]["split"])
        if resumed["meta"].get("dataset_hash") != dataset.content_hash():
            raise ValueError(f"{resume}: checkpoint was trained on another dataset (hash differs)")
    else:
        scene_ids = list(scenes) if scenes else list(dataset.study.scenes)
        eligible = split_participants(dataset, seed=seed, scenes=scene_ids)
        split = eligible if train_ids is None else Split(sorted(train_ids), sorted(set(eligible.train + eligible.test) - set(train_ids)), seed)
    scene_defs = [dataset.scene(s) for s in scene_ids]
    config = config or preset_for_scenes(scene_defs)
    if epochs is not None:
        config = config.replace(epochs=epochs)

    if resumed is not None:
        words = WordVectorStore.from_dict(resumed["embeddings"])
    else:
        from server.config import get_settings

        words = WordVectorStore(embeddings or get_settings().embeddings)
        real = [(o.name, object_key(s, o)) for s, o in _dataset_objects(scene_defs) if s.kind == "real"]
        if real:
            words(real)  # embed every real object of these scenes now: OOV fails before training
            config = config.replace(word_dim=words.dim())

    normaliser = (Normaliser.from_dict(resumed["normaliser"]) if resumed is not None
                  else Normaliser.fit(training_positions(dataset, split.train, scene_ids)))
    index = ObjectIndex.build(_dataset_objects(scene_defs), words, config.word_dim, config.feature_dim)
    data = build_training_tensors(dataset, split.train, scene_ids, normaliser, index, config.position_size, config.noise_for_scene)

    torch.manual_seed(seed)
    trainer = Trainer(data, index.table(), config, device)
    if resumed is not None:
        trainer.model.load_state_dict(resumed["model"])
        trainer.load_state(resumed["training"])
    meta = {
        "dataset_hash": dataset.content_hash(), "study": dataset.study.name, "scenes": scene_ids,
        "split": split.to_dict(), "code_version": code_version(), "seed": seed,
        "device": str(device), "epoch": trainer.epoch,
    }
    trained = TrainedNeatNet(trainer.model, normaliser, words, meta)

    out = Path(out_dir) if out_dir is not None else None
    checkpoint = out / CHECKPOINT_NAME if out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    metrics = (out / METRICS_NAME).open("a" if resumed is not None else "w") if out else None

    def save() -> None:
        meta["epoch"] = trainer.epoch
        trained.save(checkpoint, trainer.state())

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, initial=trainer.epoch, unit="epoch", dynamic_ncols=True)
    try:
        while trainer.epoch < config.epochs:
            row = trainer.run_epoch()
            if metrics:
                metrics.write(json.dumps(row) + "\n")
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.3g}", refresh=False)
                bar.update(1)
            if not math.isfinite(row["loss"]):
                raise FloatingPointError(f"loss became {row['loss']} at epoch {row['epoch']}; lower the learning rate")
            if checkpoint and trainer.epoch % checkpoint_every == 0:
                metrics.flush()
                save()
    finally:
        if bar is not None:
            bar.close()
        if metrics:
            metrics.close()
    if checkpoint:
        save()
    trainer.model.eval()
    meta["epoch"] = trainer.epoch
    return TrainResult(trained, trainer.history, split, checkpoint, time.perf_counter() - started, trainer.steps)


# --- evaluation helpers --------------------------------------------------------------------------


def user_examples(dataset: Dataset, participant_id: str, scene_ids: Sequence[str]) -> list[Example]:
    """A participant's submitted arrangements of `scene_ids` as inference Examples."""
    p = next(p for p in dataset.participants if p.id == participant_id)
    return [Example(dataset.scene(a.scene), a.placements) for a in p.arrangements if a.state == "submitted" and a.scene in scene_ids]


def reconstruction_error(trained: TrainedNeatNet, dataset: Dataset, participant_ids: Sequence[str], *, zero_u: bool = False) -> float:
    """Mean position error (metres) reconstructing each participant's scenes from all of them."""
    scene_ids = trained.meta["scenes"]
    queries, truths = [], []
    for pid in participant_ids:
        examples = user_examples(dataset, pid, scene_ids)
        if examples:
            queries.append((examples, [Target(ex.scene, [p.object for p in ex.placements if p.placed]) for ex in examples]))
            truths.append(examples)
    errors = []
    for (_, _), examples, predicted in zip(queries, truths, trained.predict_batch(queries, zero_u=zero_u)):
        for ex, poses in zip(examples, predicted):
            errors += [math.hypot(poses[p.object].x - p.x, poses[p.object].y - p.y) for p in ex.placements if p.placed]
    return float(np.mean(errors)) if errors else float("nan")
