"""A trained NeatNet: self-describing checkpoints and inference from example arrangements.

    trained = TrainedNeatNet.from_checkpoint("runs/dining/checkpoint.pt")
    poses = predict_positions(trained, [Example(scene, placements)], [Target(scene)])

Checkpoints are `torch.save`d plain dicts of tensors / numbers / strings and are read with
`torch.load(weights_only=True)` only. They hold the config, weights, optimiser / scheduler / RNG
state (so training resumes bit-identically), the normalisation, the embedding source and the word
vector of every real object of the trained scenes (inference needs no embedding file for them),
the dataset hash, the participant split, the scenes and the code version.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Hashable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from cachetools import LRUCache

from model.data import Example, Normaliser, ObjectIndex, Pose, SceneInstance, Split, Target, object_key, pack_scenes
from model.embeddings import embed_names
from model.neatnet import (
    FIT_ROWS,
    NeatNet,
    NeatNetConfig,
    ObjectTable,
    Observation,
    SceneGraphs,
    latent_grid,
    shrinkage_gain,
    yaw_from_output,
)
from sim_scenes.schema import Scene, semantic_features

CHECKPOINT_FORMAT = "tidysim-neatnet"
CHECKPOINT_VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
METRICS_NAME = "metrics.jsonl"


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class WordVectorStore:
    """Word vectors by object name: those stored with the model first, then the configured source
    (`parts`: each name as its phrase, head word and other words, `embed_names`)."""

    def __init__(self, source: str, vectors: dict[str, np.ndarray] | None = None, parts: bool = False):
        self.source, self.parts = source, parts
        self.vectors: dict[str, np.ndarray] = dict(vectors or {})

    def __call__(self, names: Sequence[tuple[str, str]]) -> dict[str, np.ndarray]:
        missing = [(n, ref) for n, ref in names if n not in self.vectors]
        if missing:
            self.vectors.update(embed_names(missing, self.source, self.parts))
        return {n: self.vectors[n] for n, _ in names}

    def dim(self) -> int | None:
        return next((len(v) for v in self.vectors.values()), None)

    def to_dict(self) -> dict:
        names = sorted(self.vectors)
        tensor = torch.tensor(np.stack([self.vectors[n] for n in names]) if names else np.zeros((0, 0)), dtype=torch.float32)
        return {"source": self.source, "names": names, "vectors": tensor, "parts": self.parts}

    @classmethod
    def from_dict(cls, d: dict) -> WordVectorStore:
        return cls(d["source"], {n: d["vectors"][i].numpy() for i, n in enumerate(d["names"])}, d.get("parts", False))


LAYOUT_CACHE_SCENES = 1024  # scenes whose packing layout (SceneLayout) is kept per model
FIT_CACHE_USERS = 1024  # fitted (u, offsets, residuals) kept per model: one per distinct set of examples
GRID_CACHE_SCENES = 256  # example scenes whose grid decodes are kept (~70 kB each for 10 objects)
GRID_CACHE_ROWS = 1 << 21  # above this many grid x example node rows a batch decodes as it goes


class LRU:
    """A bounded least-recently-used map (cachetools' LRUCache), thread-safe: every access holds
    the lock, as cachetools' caches are not safe to share between threads."""

    def __init__(self, size: int) -> None:
        self._items: LRUCache[Hashable, Any] = LRUCache(maxsize=size)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def get(self, key: Hashable) -> Any:
        """The value (now the most recently used), or None."""
        with self._lock:
            return self._items.get(key)

    def put(self, key: Hashable, value: Any) -> None:
        """Store `value`, dropping the least recently used entry when full."""
        with self._lock:
            self._items[key] = value


@dataclass
class SceneLayout:
    """What packing a scene's nodes needs of the scene, built once per scene object (scenes are
    immutable) for one model's word vectors and normaliser: each object's place in the scene, its
    row's identity in a batch's ObjectTable, its semantic input, the scene's normalisation."""

    scene: Scene
    words_store: WordVectorStore
    normaliser: Normaliser
    position: dict[str, int]  # object id -> index in scene.objects
    keys: list[str]  # per object: its table row's identity ("word:" + name for a real object, whose input is its name's vector)
    words: np.ndarray  # [n, word_dim]
    features: np.ndarray  # [n, feature_dim]
    is_real: np.ndarray  # [n] bool
    centre: np.ndarray  # [2]
    scale: float

    @classmethod
    def build(cls, scene: Scene, words: WordVectorStore, normaliser: Normaliser, word_dim: int, feature_dim: int) -> SceneLayout:
        """As ObjectIndex.build and Normaliser.centre_scale give them (the same errors)."""
        objs = scene.objects
        vectors = np.zeros((len(objs), word_dim), np.float32)
        features = np.zeros((len(objs), feature_dim), np.float32)
        real = scene.kind == "real"
        if real:
            found = words([(o.name, object_key(scene, o)) for o in objs]) if objs else {}
            for i, o in enumerate(objs):
                vec = np.asarray(found[o.name], np.float32)
                if vec.shape != (word_dim,):
                    raise ValueError(f"word vector of {o.name!r} has shape {vec.shape}, model expects ({word_dim},)")
                vectors[i] = vec
            keys = [f"word:{o.name}" for o in objs]
        else:
            for i, o in enumerate(objs):
                features[i] = semantic_features(o)
            keys = [object_key(scene, o) for o in objs]
        centre, scale = normaliser.centre_scale(scene)
        return cls(
            scene,
            words,
            normaliser,
            {o.id: i for i, o in enumerate(objs)},
            keys,
            vectors,
            features,
            np.full(len(objs), real),
            np.asarray(centre, np.float64),
            scale,
        )

    def normalised(self, poses: np.ndarray, position_size: int) -> np.ndarray:
        """poses [n, 3] (x, y, yaw) -> [n, P] float32 as Normaliser.normalise (+ sin, cos yaw)."""
        pos = (poses[:, :2] - self.centre) / self.scale
        if position_size == 4:
            pos = np.concatenate([pos, np.sin(poses[:, 2:]), np.cos(poses[:, 2:])], axis=1)
        return pos.astype(np.float32)


class BatchTable:
    """The rows of one batch's ObjectTable, added a scene at a time (each scene's objects once)."""

    def __init__(self) -> None:
        self.rows: dict[str, int] = {}
        self.blocks: list[tuple[SceneLayout, np.ndarray]] = []
        self._of: dict[int, np.ndarray] = {}

    def rows_of(self, layout: SceneLayout) -> np.ndarray:
        """[n] the table rows of the layout's objects."""
        rows = self._of.get(id(layout))
        if rows is None:
            rows = self._of[id(layout)] = np.array([self.rows.setdefault(k, len(self.rows)) for k in layout.keys], np.int64)
            self.blocks.append((layout, rows))
        return rows

    def index(self, word_dim: int, feature_dim: int) -> ObjectIndex:
        n = len(self.rows)
        words, features, is_real = np.zeros((n, word_dim), np.float32), np.zeros((n, feature_dim), np.float32), np.zeros(n, bool)
        for layout, rows in self.blocks:  # a row shared by two scenes is the same name: the same input
            words[rows], features[rows], is_real[rows] = layout.words, layout.features, layout.is_real
        return ObjectIndex(list(self.rows), dict(self.rows), words, features, is_real)


def weights_stamp(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """A copy of a model's parameters and buffers, flattened: the caches of one set of weights
    hold while it is equal. Compared by value: training updates the parameters in place as views
    of one flat tensor (model/trainer.py flat_parameters), which their version counters do not see."""
    with torch.no_grad():
        return torch.cat([t.detach().reshape(-1).to(torch.float32) for t in tensors])


def user_subset(graphs: SceneGraphs, users: list[int]) -> tuple[SceneGraphs, list[int]]:
    """The scenes of `users` (renumbered 0..len(users)-1, in that order) and their rows in `graphs`."""
    renumber = torch.full((graphs.num_users,), -1, dtype=torch.long, device=graphs.scene_user.device)
    renumber[torch.tensor(users, dtype=torch.long, device=renumber.device)] = torch.arange(len(users), device=renumber.device)
    rows = torch.nonzero(renumber[graphs.scene_user] >= 0).flatten()
    sub = SceneGraphs(
        graphs.node_object[rows],
        graphs.pos[rows],
        graphs.present[rows],
        graphs.visible[rows],
        renumber[graphs.scene_user[rows]],
        len(users),
    )
    return sub, rows.tolist()


class FitCache:
    """Exact caches of the latent fit for one set of weights (TrainedNeatNet._infer_users):
    - fits: a user's (u [L], offsets [S_user, 2], squared residuals [S_user]) by the content of
      their examples (each example's objects - their semantic input - and normalised poses): the fit is deterministic and depends
      on nothing else, so a user who sends the same examples again gets the same answer;
    - grids: each example scene's decodes with every point of the grid, [G, n, P], by the scene's
      objects alone (a decode does not read the positions the user gave)."""

    def __init__(self, stamp: torch.Tensor) -> None:
        self.stamp = stamp
        self.fits = LRU(FIT_CACHE_USERS)
        self.grids = LRU(GRID_CACHE_SCENES)

    @staticmethod
    def keys(table: ObjectTable, graphs: SceneGraphs) -> tuple[list[bytes], list[tuple]]:
        """(each scene's object key, each user's examples key)."""
        visible = graphs.visible.cpu().numpy()
        rows = graphs.node_object.cpu().numpy()
        semantic = [t.cpu().numpy() for t in (table.words, table.features, table.is_real)]
        pos = graphs.pos.cpu().numpy()
        scene_keys = [b"".join(part[rows[i][visible[i]]].tobytes() for part in semantic) for i in range(len(rows))]
        per_user: list[list] = [[] for _ in range(graphs.num_users)]
        for i, user in enumerate(graphs.scene_user.tolist()):
            per_user[user].append((scene_keys[i], pos[i][visible[i]].tobytes()))
        return scene_keys, [tuple(scenes) for scenes in per_user]

    def grid_decodes(
        self, model: NeatNet, table: ObjectTable, graphs: SceneGraphs, scene_keys: list[bytes]
    ) -> torch.Tensor | None:
        """[G, S, N, P] every scene of `graphs` decoded with every grid point (zero where not
        visible), decoding only the scenes not cached; None without a grid or above GRID_CACHE_ROWS."""
        grid = latent_grid(model.config.latent_dim, graphs.pos.device)
        s, n = graphs.visible.shape
        if grid is None or grid.shape[0] * s * n > GRID_CACHE_ROWS:
            return None
        found = {key: self.grids.get(key) for key in scene_keys}
        new = [scene_keys.index(key) for key, value in found.items() if value is None]
        if new:
            with torch.inference_mode():
                rows = torch.tensor(new, device=graphs.pos.device)
                part = SceneGraphs(
                    graphs.node_object[rows],
                    graphs.pos[rows],
                    graphs.present[rows],
                    graphs.visible[rows],
                    torch.arange(len(new), device=rows.device),
                    len(new),
                )
                semantics = model.node_semantics(table, part.node_object)
                per_chunk = max(1, FIT_ROWS // part.visible.numel())  # bounded memory, as the search without a cache
                chunks = [
                    model.decode_examples(semantics, part, chunk.unsqueeze(1).expand(-1, len(new), -1))
                    for chunk in grid.split(per_chunk)
                ]
                pred = torch.cat(chunks)  # [G, S_new, N, P]
                for j, i in enumerate(new):
                    found[scene_keys[i]] = pred[:, j, part.visible[j]].clone()
                    self.grids.put(scene_keys[i], found[scene_keys[i]])
        out = torch.zeros(grid.shape[0], s, n, model.config.position_size, device=graphs.pos.device)
        for i, key in enumerate(scene_keys):
            out[:, i, graphs.visible[i]] = found[key]
        return out


@dataclass
class TrainedNeatNet:
    """A trained network plus everything needed to use it on scenes and names."""

    model: NeatNet
    normaliser: Normaliser
    words: WordVectorStore
    meta: dict[str, Any] = field(default_factory=dict)  # dataset_hash, study, scenes, split, code_version, epoch
    _fits: FitCache | None = field(default=None, init=False, repr=False, compare=False)
    # the model's parameters and buffers, listed once (walking the modules cost more than a hit):
    # optimisers, load_state_dict, .to() and flat_parameters all keep these tensor objects
    _weights: tuple[NeatNet, list[torch.Tensor]] | None = field(default=None, init=False, repr=False, compare=False)
    # each scene's SceneLayout by the scene object's id (the layout holds the scene: no id reused)
    _layouts: LRU = field(default_factory=lambda: LRU(LAYOUT_CACHE_SCENES), init=False, repr=False, compare=False)

    @property
    def config(self) -> NeatNetConfig:
        return self.model.config

    @property
    def split(self) -> Split | None:
        return Split.from_dict(self.meta["split"]) if "split" in self.meta else None

    def recorded_split(self) -> Split:
        """The participant split the model was trained with; ValueError for a model that records
        none (one built in code rather than by `tidysim train`), which has no test users."""
        split = self.split
        if split is None:
            raise ValueError("the model records no participant split (meta['split'])")
        return split

    def save(self, path: str | Path, training_state: dict | None = None) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            # clone: weights may be views of one flat tensor
            "model": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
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
        if "ctx_query.weight" in payload.get("model", {}):
            raise ValueError(
                f"{path}: trained with an earlier design of the observed-object context, which this version "
                "cannot run; train it again (tidysim train / models fit with --set observed_input=true)"
            )
        return payload

    @classmethod
    def from_payload(cls, payload: dict, device: torch.device | str | None = None) -> TrainedNeatNet:
        model = NeatNet(NeatNetConfig.from_dict(payload["config"]))
        model.load_state_dict(payload["model"])
        model.to(device or default_device()).eval()
        return cls(
            model, Normaliser.from_dict(payload["normaliser"]), WordVectorStore.from_dict(payload["embeddings"]), payload["meta"]
        )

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
        return self._infer_users(index.table(self.device), encoder.to(self.device))[0].cpu().numpy()

    def _user_means(self, table: ObjectTable, encoder: SceneGraphs, semantic: torch.Tensor | None) -> torch.Tensor:
        """mu [U, L] (NeatNet.user_vectors); `semantic`: the extractor's output for the table, if known."""
        with torch.no_grad():
            if semantic is None:
                return self.model.user_vectors(table, encoder)[0]
            s = F.embedding(encoder.node_object, semantic)  # NeatNet.node_semantics
            return self.model.encode(s, encoder.pos, encoder.visible, encoder.scene_user, encoder.num_users)[0]

    def _infer_users(
        self,
        table: ObjectTable,
        encoder: SceneGraphs,
        mean_only: Sequence[bool] = (),
        semantic: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Each user's u [U, L] (the posterior mean; fitted to the examples with latent_fit_steps),
        each example scene's (x, y) offset [S, 2] (zero unless fit_offset; NeatNetConfig) and its
        squared residual from the fitted decode [S] (NeatNet.example_residuals; None without a fit).
        Users flagged in `mean_only` take the posterior mean (zero offset, NaN residual: no
        shrinkage). A fit is cached per user's examples (FitCache): a user who sends the same
        examples again gets the same answer without a new fit."""
        if self.config.latent_fit_steps <= 0 or (mean_only and all(mean_only)):
            mu = self._user_means(table, encoder, semantic)
            squared = (
                None
                if self.config.latent_fit_steps <= 0
                else torch.full((encoder.visible.shape[0],), float("nan"), device=mu.device)
            )
            return mu, torch.zeros(encoder.visible.shape[0], 2, device=mu.device), squared
        cache = self._fit_cache()
        scene_keys, keys = cache.keys(table, encoder)
        found = [cache.fits.get(key) for key in keys]
        if any(mean_only):
            mu = self._user_means(table, encoder, semantic)
            per_user = torch.bincount(encoder.scene_user, minlength=encoder.num_users).tolist()
            for user, mean in enumerate(mean_only):
                if mean:
                    found[user] = (
                        mu[user],
                        torch.zeros(per_user[user], 2, device=mu.device),
                        torch.full((per_user[user],), float("nan"), device=mu.device),
                    )
        missing = [user for user, fit in enumerate(found) if fit is None]
        if missing:
            sub, scenes = user_subset(encoder, missing)
            u, offsets, squared = self._fit_users(table, sub, cache, [scene_keys[i] for i in scenes])
            for i, user in enumerate(missing):
                mine = sub.scene_user == i
                found[user] = (u[i], offsets[mine], squared[mine])
                cache.fits.put(keys[user], found[user])
        u = torch.stack([fit[0] for fit in found])
        order = torch.argsort(encoder.scene_user, stable=True)  # the users' scenes, in the order the fits hold them
        offsets = torch.empty(encoder.visible.shape[0], 2, device=u.device)
        squared = torch.empty(encoder.visible.shape[0], device=u.device)
        if found:
            offsets[order], squared[order] = torch.cat([fit[1] for fit in found]), torch.cat([fit[2] for fit in found])
        return u, offsets, squared

    def _fit_users(
        self,
        table: ObjectTable,
        encoder: SceneGraphs,
        cache: FitCache,
        scene_keys: list[bytes],
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The fit itself (NeatNet.fit_user_vectors), the grid's decodes from the cache when they fit in memory."""
        with torch.no_grad():
            mu, _ = self.model.user_vectors(table, encoder)
        grid_pred = cache.grid_decodes(self.model, table, encoder, scene_keys)
        u = self.model.fit_user_vectors(table, encoder, mu, self.config.latent_fit_steps, grid_pred)
        with torch.no_grad():
            s = self.model.node_semantics(table, encoder.node_object)
            pred = self.model.decode_examples(s, encoder, u.unsqueeze(0))[0]  # [S, N, P]
            return u, self.model.example_offsets(pred, encoder)[:, 0, :2], self.model.example_residuals(pred, encoder)

    def _fit_cache(self) -> FitCache:
        """This model's caches; emptied when its weights change (training, load_state_dict)."""
        if self._weights is None or self._weights[0] is not self.model:
            self._weights = (self.model, [*self.model.parameters(), *self.model.buffers()])
        stamp = weights_stamp(self._weights[1])
        if self._fits is None or self._fits.stamp.shape != stamp.shape or not torch.equal(self._fits.stamp, stamp):
            self._fits = FitCache(stamp)
        return self._fits

    def layout(self, scene: Scene) -> SceneLayout:
        """The scene's SceneLayout for this model's word vectors and normaliser (cached)."""
        found = self._layouts.get(id(scene))
        if (
            found is None
            or found.scene is not scene
            or found.words_store is not self.words
            or found.normaliser is not self.normaliser
        ):
            found = SceneLayout.build(scene, self.words, self.normaliser, self.config.word_dim, self.config.feature_dim)
            self._layouts.put(id(scene), found)
        return found

    def _pack(
        self,
        queries: Sequence[tuple[Sequence[Example], Sequence[Target]]],
    ) -> tuple[ObjectIndex, SceneGraphs, SceneGraphs]:
        """The queries' objects, encoder graphs (their examples, in order) and decoder graphs (their
        targets): an example's placed objects in the scene's order, all visible (model.data.known_instance);
        a target's objects in its order, the observed ones (Target.observed) at their normalised
        poses and visible, the others at zero. Each scene's objects are looked up once (SceneLayout)
        and a node's row is taken from its scene's."""
        c = self.config
        table = BatchTable()
        enc, dec = [], []
        # An instance's rows stay the int64 array the table gives (no list per graph): pack_scenes
        # takes only their len() and assigns them into an int64 array.
        for u, (examples, targets) in enumerate(queries):
            for ex in examples:
                layout = self.layout(ex.scene)
                placed = {p.object: p for p in ex.placements if p.placed}
                found = sorted((layout.position[o], p) for o, p in placed.items() if o in layout.position)
                at = np.array([i for i, _ in found], np.int64)
                poses = np.array([(p.x, p.y, p.yaw) for _, p in found], np.float64).reshape(-1, 3)
                rows = table.rows_of(layout)[at]
                enc.append(SceneInstance(u, rows, layout.normalised(poses, c.position_size), np.ones(len(at), bool)))
            for t in targets:
                layout = self.layout(t.scene)
                at = np.array([layout.position[o] for o in t.object_ids], np.int64)
                seen = t.observed
                known = np.array([o in seen for o in t.object_ids], bool)
                poses = np.array(
                    [(seen[o].x, seen[o].y, seen[o].yaw) if o in seen else (0.0, 0.0, 0.0) for o in t.object_ids], np.float64
                ).reshape(-1, 3)
                pos = layout.normalised(poses, c.position_size)
                pos[~known] = 0.0
                dec.append(SceneInstance(u, table.rows_of(layout)[at], pos, known))
        n = len(queries)
        return table.index(c.word_dim, c.feature_dim), pack_scenes(enc, n, c.position_size), pack_scenes(dec, n, c.position_size)

    def predict_batch(
        self, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]], *, zero_u: bool = False
    ) -> list[list[dict[str, Pose]]]:
        if not queries:
            return []
        for u, (examples, _) in enumerate(queries):
            if not zero_u and not any(any(p.placed for p in ex.placements) for ex in examples):
                raise ValueError(f"query {u}: no placed object in the examples; NeatNet needs at least one (or zero_u=True)")
        index, encoder, decoder = self._pack(queries)
        table, encoder, decoder = index.table(self.device), encoder.to(self.device), decoder.to(self.device)
        if self.model.training:  # (eval() walks every module: a measurable cost per served batch)
            self.model.eval()
        # what the robot sees: a query whose target has observed objects is decoded given them, with
        # the encoder's mean as u (one forward pass); the latent fit is for whole-scene predictions
        observing = [self.config.observed_input and any(t.observed for t in targets) for _, targets in queries]
        # without a latent fit in the batch (its Adam steps need autograd) all of it runs in
        # inference mode: the same operations, without autograd's bookkeeping (~0.5 ms a batch)
        fit_free = zero_u or self.config.latent_fit_steps <= 0 or all(observing)
        with torch.inference_mode(fit_free):
            with torch.no_grad():  # the semantic extractor once for the encoder and the decoder (node_semantics)
                inputs = self.model.semantic.inputs(table)
                semantic = self.model.semantic.from_inputs(inputs)
            if zero_u:
                u, offsets, squared = torch.zeros(len(queries), self.config.latent_dim, device=self.device), None, None
            else:
                u, offsets, squared = self._infer_users(table, encoder, observing, semantic)
            # a target scene the user gave an example of takes that example's offset (zero without
            # fit_offset) and moves towards the example by its shrinkage gain (zero without a fit)
            user_examples = [(user, ex) for user, (examples, _) in enumerate(queries) for ex in examples]  # encoder's order
            example_scenes = [(user, ex.scene.id) for user, ex in user_examples]
            offset_of = {} if offsets is None else dict(zip(example_scenes, offsets.cpu().numpy()))
            gain_of = self._example_gains(encoder, squared, [scene for _, scene in example_scenes])
            example_of = dict(zip(example_scenes, (ex for _, ex in user_examples)))
            with torch.no_grad():
                s = F.embedding(decoder.node_object, semantic)
                seen = None
                if any(observing):
                    seen = Observation(decoder.visible, decoder.observed_positions(), inputs[decoder.node_object.flatten()])
                pred = self.model.decode(s, decoder.present, u[decoder.scene_user], seen).cpu().numpy()  # [T, N, P]
        yaw = yaw_from_output(torch.from_numpy(pred)).numpy() if self.config.predict_yaw else np.zeros(pred.shape[:2])
        out: list[list[dict[str, Pose]]] = []
        k = 0
        for user, (_, targets) in enumerate(queries):
            per_user = []
            for t in targets:
                objs = t.objects()
                key = (user, t.scene.id)
                xy = pred[k, : len(objs), :2] + offset_of.get(key, 0.0)
                if gain_of.get(key, 0.0) > 0.0:
                    xy = self._towards_example(t.scene.id, objs, xy, example_of[key], gain_of[key])
                xy = self.normaliser.denormalise(t.scene, xy).tolist()  # (an unknown scene: scaled by its surface)
                per_user.append({o.id: Pose(x, y, w) for o, (x, y), w in zip(objs, xy, yaw[k, : len(objs)].tolist())})
                k += 1
            out.append(per_user)
        return out

    def _example_gains(self, encoder: SceneGraphs, squared: torch.Tensor | None, scene_ids: list[str]) -> dict:
        """(user, scene id) -> shrinkage gain of that example (NeatNet.shrinkage_gain); empty
        without a fit, without example_shrinkage or without a noise estimate for the scenes."""
        noise_of = self.config.example_noise or {}
        if squared is None or not self.config.example_shrinkage or not noise_of:
            return {}
        noise = torch.tensor([noise_of.get(scene, float("nan")) for scene in scene_ids], device=squared.device)
        gains = shrinkage_gain(squared, self.model.residual_freedom(encoder.visible), noise).tolist()
        return dict(zip(zip(encoder.scene_user.tolist(), scene_ids), gains))

    def _towards_example(self, scene_id: str, objs: list, xy: np.ndarray, example: Example, gain: float) -> np.ndarray:
        """Normalised predicted (x, y) [n, 2] of `objs`, each object the example placed moved by
        `gain` of the way to its place in the example."""
        placed = {p.object: (p.x, p.y) for p in example.placements if p.placed}
        mine = np.array([o.id in placed for o in objs])
        if not mine.any():
            return xy
        xy = xy.copy()
        seen = self.normaliser.normalise(scene_id, np.array([placed[o.id] for o in objs if o.id in placed], np.float64))
        xy[mine] += gain * (seen - xy[mine])
        return xy

    def estimate_example_noise(self, users: Sequence[Sequence[Example]]) -> dict[str, float]:
        """scene id -> the median over `users` (training users) of their example's squared
        residual from its fitted decode per degree of freedom (NeatNetConfig.example_noise)."""
        index, encoder, _ = self._pack([(examples, []) for examples in users])
        if self.model.training:
            self.model.eval()
        encoder = encoder.to(self.device)
        squared = self._infer_users(index.table(self.device), encoder)[2]
        freedom = self.model.residual_freedom(encoder.visible)
        per_dof = (squared / freedom.clamp(min=1)).cpu().numpy()
        scene_ids = np.array([ex.scene.id for examples in users for ex in examples])
        keep = freedom.cpu().numpy() > 0
        return {str(scene): float(np.median(per_dof[keep & (scene_ids == scene)])) for scene in dict.fromkeys(scene_ids[keep])}


def predict_positions(
    trained: TrainedNeatNet, examples: Sequence[Example], targets: Sequence[Target], *, zero_u: bool = False
) -> list[dict[str, Pose]]:
    """One user's example arrangements -> one {object id: Pose} per target (see docs/model.md)."""
    return trained.predict_batch([(examples, targets)], zero_u=zero_u)[0]


def predict_positions_batch(
    trained: TrainedNeatNet, queries: Sequence[tuple[Sequence[Example], Sequence[Target]]], *, zero_u: bool = False
) -> list[list[dict[str, Pose]]]:
    """Several users at once (one forward pass); same result as one at a time."""
    return trained.predict_batch(queries, zero_u=zero_u)
