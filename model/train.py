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
import torch.nn.functional as F

from model.data import (
    Example, Normaliser, ObjectIndex, Pose, SceneInstance, Split, Target, TrainingTensors, build_training_tensors,
    known_instance, object_key, pack_scenes, split_participants, training_positions,
)
from model.neatnet import NeatNet, NeatNetConfig, ObjectTable, PreparedGraphs, SceneGraphs, attention_bias, yaw_from_output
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
            "model": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},  # clone: weights may be views of one flat tensor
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
        if self.model.training:  # (eval() walks every module: a measurable cost per served batch)
            self.model.eval()
        with torch.no_grad():
            mu, _ = self.model.user_vectors(index.table(self.device), encoder.to(self.device))
        return mu.cpu().numpy()

    def _pack(self, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]]) -> tuple[ObjectIndex, SceneGraphs, SceneGraphs]:
        c = self.config
        example_scenes = {ex.scene.id: ex.scene for examples, _ in queries for ex in examples}
        targets = [(u, t, t.objects()) for u, (_, ts) in enumerate(queries) for t in ts]
        objects = [(scene, o) for scene in example_scenes.values() for o in scene.objects]
        objects += [(t.scene, o) for _, t, objs in targets for o in objs]
        index = ObjectIndex.build(objects, self.words, c.word_dim, c.feature_dim)
        enc = [known_instance(u, ex.scene, ex.placements, index, self.normaliser, c.position_size)
               for u, (examples, _) in enumerate(queries) for ex in examples]  # fmt: skip
        dec = [SceneInstance(u, [index.rows[object_key(t.scene, o)] for o in objs],
                             np.zeros((len(objs), c.position_size), np.float32), np.zeros(len(objs), bool))
               for u, t, objs in targets]  # fmt: skip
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
        if self.model.training:  # (eval() walks every module: a measurable cost per served batch)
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
    pos: torch.Tensor, present: torch.Tensor, noise_std: torch.Tensor, config: NeatNetConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-time encoder input for users [U, K, N, P] / [U, K, N] at once: Gaussian noise on
    (x, y) (std per scene slot, noise_std [K]) and the visible mask after node masking and scene
    masking (a hidden scene is still decoded; each user keeps at least one visible scene)."""
    noise = torch.randn_like(pos[..., :2]) * noise_std.view(1, -1, 1, 1)  # [U, K, N, 2]
    noisy = torch.cat([pos[..., :2] + noise, pos[..., 2:]], dim=3)
    visible = present
    if config.node_masking > 0:
        visible = visible & (torch.rand(present.shape, device=present.device) >= config.node_masking)
    if config.scene_masking > 0:
        exists = present.any(dim=2)  # [U, K]
        score = torch.rand(exists.shape, device=present.device).masked_fill(~exists, -1.0)
        hidden = (score < config.scene_masking) & exists
        keep = torch.nn.functional.one_hot(score.argmax(dim=1), exists.shape[1]).bool()  # best-scored scene survives
        visible = visible & ~(hidden & ~keep).unsqueeze(2)
    return noisy, visible


def flat_parameters(model: torch.nn.Module) -> torch.nn.Parameter:
    """Re-home every parameter of `model` (and its .grad) as a view into one flat tensor (and one
    flat gradient), returned as a single Parameter for the optimiser. SGD then updates all
    weights in a few tensor operations instead of a few per parameter tensor, and zeroing the
    gradients is one fill. Autograd accumulates into the existing .grad views in place, so the
    arithmetic is exactly that of SGD over the separate tensors. Call after moving the model to
    its device; zero gradients with `flat.grad.zero_()` (never set them to None)."""
    params = list(model.parameters())
    flat = torch.nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat.data[offset : offset + n].view_as(p)
        p.grad = flat.grad[offset : offset + n].view_as(p)
        offset += n
    return flat


class Trainer:
    """The optimisation loop of one run; state round-trips through checkpoints.

    Per epoch the users are permuted and augmented all at once; a batch is then a slice of
    consecutive users, flattened to [B * K] scene graphs (the supergraph) - no Python loop over
    users, scenes or nodes, one forward and one backward pass per batch."""

    def __init__(self, data: TrainingTensors, objects: ObjectTable, config: NeatNetConfig, device: torch.device):
        self.data, self.objects, self.config, self.device = data.to(device), objects.to(device), config, device
        self.model = NeatNet(config).to(device)
        self.flat = flat_parameters(self.model)
        self.optimizer = torch.optim.SGD([self.flat], lr=config.lr, momentum=config.momentum)
        self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.optimizer, mode="min", factor=config.lr_factor, patience=config.lr_patience, cooldown=config.lr_cooldown
        )
        self.epoch = 0
        self.steps = 0
        self.history: list[dict[str, float]] = []
        self._noise = self.data.noise_std
        self.num_objects = self.objects.is_real.shape[0]

    def state(self) -> dict:
        state = {
            "epoch": self.epoch, "steps": self.steps, "history": self.history,
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "rng_state": torch.get_rng_state(),
        }
        if self.device.type == "cuda":
            state["cuda_rng_state"] = torch.cuda.get_rng_state(self.device)
        return state

    def load_state(self, state: dict) -> None:
        self.epoch, self.steps, self.history = state["epoch"], state["steps"], list(state["history"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng_state"])
        if "cuda_rng_state" in state and self.device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng_state"], self.device)

    def epoch_batches(self) -> list[tuple[PreparedGraphs, torch.Tensor, torch.Tensor, torch.Tensor]]:
        """This epoch's batches: (prepared graphs, clean target [M, P], error weights [M, P], KL
        weight) - see NeatNet.loss_weights.
        Users are shuffled and every per-node quantity is built for all users at once; a batch
        is then a slice of consecutive users (equal to `prepare` on that batch's SceneGraphs)."""
        data, c, model = self.data, self.config, self.model
        with torch.no_grad():
            order = torch.randperm(data.num_users).to(self.device)
            node_object, pos, present = data.node_object[order], data.pos[order], data.present[order]  # [U, K, N, ...]
            noisy, visible = augment(pos, present, self._noise, c)
            u, k, n = present.shape
            onehot = F.one_hot(node_object.reshape(u, k * n), self.num_objects).to(torch.float32)  # [U, K*N, O]
            encoder_input = (noisy * visible.unsqueeze(3)).view(u, k * n, pos.shape[3])
            encoder_bias = attention_bias(visible.view(u * k, n)).view(u, k, n, n)
            decoder_bias = attention_bias(present.view(u * k, n)).view(u, k, n, n)
            seen = visible.any(dim=2).to(torch.float32)  # [U, K]
            share = seen / seen.sum(dim=1, keepdim=True).clamp(min=1.0)
            node_weight = (share.unsqueeze(2) * visible).view(u, k * n)  # each user's weight of each of their nodes
            batches = []
            for start in range(0, u, c.batch_users):
                users = slice(start, start + c.batch_users)
                b = min(c.batch_users, u - start)
                eye = torch.eye(b, device=self.device).unsqueeze(2)  # [B, B, 1]
                batch = PreparedGraphs(
                    (b * k, n), onehot[users].flatten(0, 1), encoder_input[users].flatten(0, 1),
                    encoder_bias[users].flatten(0, 1), decoder_bias[users].flatten(0, 1),
                    (eye * node_weight[users].unsqueeze(0)).view(b, b * k * n),  # block diagonal: user i's nodes only
                    eye.squeeze(2).repeat_interleave(k * n, dim=0), b,  # [B*K*N, B] one-hot node -> user
                )
                weights, kl_weight = model.loss_weights(present[users].flatten(0, 1), b)
                batches.append((batch, pos[users].flatten(0, 2), weights.flatten(0, 1), kl_weight))
        return batches

    def sgd_step(self) -> None:
        """torch.optim.SGD's update (momentum, no dampening / Nesterov / weight decay) on the one
        flat parameter, without the optimiser's per-call Python machinery; the momentum buffer
        lives in self.optimizer.state so state_dict() and the LR scheduler work unchanged."""
        group = self.optimizer.param_groups[0]
        state = self.optimizer.state[self.flat]
        grad = self.flat.grad
        buf = state.get("momentum_buffer")
        with torch.no_grad():
            if buf is None:
                buf = state["momentum_buffer"] = grad.clone()
            else:
                buf.mul_(group["momentum"]).add_(grad)
            self.flat.add_(buf, alpha=-group["lr"])

    def run_epoch(self) -> dict[str, float]:
        model = self.model
        model.train()
        totals = []
        for batch, target, weights, kl_weight in self.epoch_batches():
            loss, recon, kl, _ = model.loss_terms(self.objects, batch, target, weights, kl_weight)
            self.flat.grad.zero_()
            loss.backward()
            self.sgd_step()
            totals.append(torch.stack([loss, recon, kl]).detach())
        self.steps += len(totals)
        self.epoch += 1
        loss, recon, kl = torch.stack(totals).mean(dim=0).tolist()  # the only host sync of the epoch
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
    n_test: int = 8,
    threads: int | None = 1,
    source: str | None = None,
) -> TrainResult:
    """Train NeatNet on `dataset`'s submitted arrangements of `scenes` by `train_ids` (default:
    the training users of `split_participants(dataset, n_test, seed)`). With `out_dir`:
    metrics.jsonl (one row per epoch) and checkpoint.pt (every `checkpoint_every` epochs and at
    the end). `resume`: a checkpoint to continue from (its config, split, normalisation and RNG
    state win; `epochs` may extend the run) - the result equals an uninterrupted run.
    `threads`: CPU threads while training (graphs of ~10 nodes: one thread is fastest; None
    leaves torch's setting); restored afterwards. `source`: where the data came from (meta)."""
    started = time.perf_counter()
    device = torch.device(device) if device is not None else default_device()
    resumed = TrainedNeatNet.read_checkpoint(resume) if resume else None
    if resumed is not None:
        config = NeatNetConfig.from_dict(resumed["config"])
        scene_ids = list(resumed["meta"]["scenes"])
        split = Split.from_dict(resumed["meta"]["split"])
        seed = resumed["meta"].get("seed", seed)
        if resumed["meta"].get("dataset_hash") != dataset.content_hash():
            raise ValueError(f"{resume}: checkpoint was trained on another dataset (hash differs)")
    else:
        scene_ids = list(scenes) if scenes else list(dataset.study.scenes)
        unknown = sorted(set(scene_ids) - {s.id for s in dataset.scenes})
        if unknown:
            raise ValueError(f"scenes not in the dataset: {', '.join(unknown)} (it has {', '.join(s.id for s in dataset.scenes)})")
        eligible = split_participants(dataset, n_test=n_test, seed=seed, scenes=scene_ids)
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

    previous_threads = torch.get_num_threads()
    if threads is not None and device.type == "cpu":
        torch.set_num_threads(threads)
    try:
        torch.manual_seed(seed)
        trainer = Trainer(data, index.table(), config, device)
        if resumed is not None:
            trainer.model.load_state_dict(resumed["model"])
            trainer.load_state(resumed["training"])
        meta = {
            "dataset_hash": dataset.content_hash(), "study": dataset.study.name, "source": source or f"study {dataset.study.name}",
            "scenes": scene_ids, "split": split.to_dict(), "code_version": code_version(), "torch_version": str(torch.__version__),
            "seed": seed, "device": str(device), "epoch": trainer.epoch,
        }
        trained = TrainedNeatNet(trainer.model, normaliser, words, meta)
        checkpoint = _train_loop(trainer, trained, config, Path(out_dir) if out_dir is not None else None,
                                 resumed is not None, progress, checkpoint_every)
    finally:
        torch.set_num_threads(previous_threads)
    trainer.model.eval()
    meta["epoch"] = trainer.epoch
    return TrainResult(trained, trainer.history, split, checkpoint, time.perf_counter() - started, trainer.steps)


def _train_loop(
    trainer: Trainer, trained: TrainedNeatNet, config: NeatNetConfig, out: Path | None, resumed: bool, progress: bool,
    checkpoint_every: int,
) -> Path | None:
    """Epochs until config.epochs: metrics.jsonl rows, progress bar, periodic checkpoints."""
    checkpoint = out / CHECKPOINT_NAME if out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    metrics = (out / METRICS_NAME).open("a" if resumed else "w") if out else None

    def save() -> None:
        trained.meta["epoch"] = trainer.epoch
        trained.save(checkpoint, trainer.state())

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, initial=trainer.epoch, unit="epoch", dynamic_ncols=True, desc="NeatNet")
    started = time.perf_counter()
    try:
        while trainer.epoch < config.epochs:
            row = trainer.run_epoch()
            if metrics:
                metrics.write(json.dumps({**row, "seconds": round(time.perf_counter() - started, 3)}) + "\n")
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.3g}", refresh=False)
                bar.update(1)
            if not math.isfinite(row["loss"]):
                raise FloatingPointError(f"loss became {row['loss']} at epoch {row['epoch']}; lower the learning rate")
            if checkpoint and trainer.epoch % checkpoint_every == 0 and trainer.epoch < config.epochs:
                metrics.flush()
                save()
    finally:
        if bar is not None:
            bar.close()
        if metrics:
            metrics.close()
    if checkpoint:
        save()
    return checkpoint


# --- evaluation helpers --------------------------------------------------------------------------


def user_examples(dataset: Dataset, participant_id: str, scene_ids: Sequence[str], *, drop_held_out: bool = True) -> list[Example]:
    """A participant's submitted arrangements of `scene_ids` as inference Examples (placed
    objects only; held-out objects dropped, as in the training data)."""
    p = next(p for p in dataset.participants if p.id == participant_id)
    out = []
    for a in p.arrangements:
        if a.state == "submitted" and a.scene in scene_ids:
            scene = dataset.scene(a.scene)
            held = {o.id for o in scene.objects if o.held_out} if drop_held_out else set()
            out.append(Example(scene, [pl for pl in a.placements if pl.placed and pl.object not in held]))
    return out


def position_errors(trained: TrainedNeatNet, dataset: Dataset, participant_ids: Sequence[str], *, zero_u: bool = False) -> np.ndarray:
    """Per-object position errors (metres): each participant's scenes (trained scenes, placed,
    not held-out objects) reconstructed from all of them - the known-scene task."""
    scene_ids = trained.meta["scenes"]
    queries = []
    for pid in participant_ids:
        examples = user_examples(dataset, pid, scene_ids)
        if examples:
            queries.append((examples, [Target(ex.scene, [p.object for p in ex.placements]) for ex in examples]))
    errors = []
    for (examples, _), predicted in zip(queries, trained.predict_batch(queries, zero_u=zero_u)):
        for ex, poses in zip(examples, predicted):
            errors += [math.hypot(poses[p.object].x - p.x, poses[p.object].y - p.y) for p in ex.placements]
    return np.asarray(errors)


def mean_position_errors(dataset: Dataset, train_ids: Sequence[str], participant_ids: Sequence[str], scene_ids: Sequence[str]) -> np.ndarray:
    """The Mean-Position baseline's per-object errors (metres) on the same objects as
    `position_errors`: each object's mean training position."""
    sums: dict[tuple[str, str], list[float]] = {}
    for pid in train_ids:
        for ex in user_examples(dataset, pid, scene_ids):
            for p in ex.placements:
                acc = sums.setdefault((ex.scene.id, p.object), [0.0, 0.0, 0.0])
                acc[0] += p.x
                acc[1] += p.y
                acc[2] += 1
    errors = []
    for pid in participant_ids:
        for ex in user_examples(dataset, pid, scene_ids):
            for p in ex.placements:
                sx, sy, n = sums[(ex.scene.id, p.object)]
                errors.append(math.hypot(sx / n - p.x, sy / n - p.y))
    return np.asarray(errors)


def reconstruction_error(trained: TrainedNeatNet, dataset: Dataset, participant_ids: Sequence[str], *, zero_u: bool = False) -> float:
    """Mean position error (metres) reconstructing each participant's scenes from all of them."""
    errors = position_errors(trained, dataset, participant_ids, zero_u=zero_u)
    return float(errors.mean()) if errors.size else float("nan")


def heldout_summary(trained: TrainedNeatNet, dataset: Dataset) -> dict[str, float]:
    """Known-scene error (cm) on the model's test users: NeatNet, NeatNet-No-Prefs (u = 0) and
    Mean-Position, each the mean over all their objects."""
    split = trained.split
    scene_ids = trained.meta["scenes"]
    cm = lambda errors: round(100 * float(errors.mean()), 2) if errors.size else float("nan")  # noqa: E731
    return {
        "test_users": len(split.test),
        "neatnet_cm": cm(position_errors(trained, dataset, split.test)),
        "no_prefs_cm": cm(position_errors(trained, dataset, split.test, zero_u=True)),
        "mean_position_cm": cm(mean_position_errors(dataset, split.train, split.test, scene_ids)),
    }
