"""NeatNet and its ablation NeatNet-No-Prefs behind the Method interface: thin wrappers over
`model.train` and `model.checkpoint` (docs/model.md). torch is imported only when used.

- fit: `model.train.train` on the TrainingData's dataset, restricted to its scenes and training users;
  the config is the paper's preset for the scenes' kind (node / scene masking when asked) plus
  `overrides` (any NeatNetConfig field, e.g. epochs, latent_dim).
- predict: the user's example arrangements go through the encoder (objects absent from an example
  are masked), the decoder lays out the *whole* target scene (held-out objects only when asked
  for) and the asked objects are returned.
- The target scene's example objects that are not asked for are observed: the decoder places the
  others given them (NeatNetConfig.observed_input), and the answers are moved the least distance
  that keeps them clear of them and of each other (NeatNetConfig.keep_clear, model.placement).
- NeatNet-No-Prefs decodes with u = 0 and nothing observed (the user's examples ignored). It can share a fitted NeatNet's network (`share_from`), so
  an experiment trains once for both rows.
- state_dict: the checkpoint path (the checkpoint itself is NeatNet's self-describing file).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

from model.data import Example, PlacedPose
from model.methods.base import Method, NotApplicable, Pose, Target, TrainingData, UserExamples, register
from model.placement import kept_clear_many
from sim_scenes.schema import Scene

if TYPE_CHECKING:  # model.neatnet imports torch
    from model.neatnet import NeatNetConfig, SceneKind


def decoder_objects(target: Target) -> list[str]:
    """The decoder's graph: the whole scene as it was in training (held-out objects are dropped from
    training data, so they are left out too) plus whatever is asked for. Leaving the office laptop
    in the graph of a known-scene query would show the decoder a node it never saw next to the
    others and shift their attention."""
    asked = set(target.object_ids)
    return [o.id for o in target.scene.objects if not o.held_out or o.id in asked]


def _same_training(out_dir: str | None, config: NeatNetConfig, scenes: list[str], train_ids: list[str], seed: int) -> Path | None:
    """The checkpoint in `out_dir` if it belongs to exactly this training (config, scenes, training
    users, seed; training itself checks the dataset hash), else None."""
    if out_dir is None:
        return None
    from model.checkpoint import CHECKPOINT_NAME, TrainedNeatNet  # noqa: PLC0415 keeps torch out of this module's imports

    path = Path(out_dir) / CHECKPOINT_NAME
    if not path.exists():
        return None
    stored = TrainedNeatNet.read_checkpoint(path)
    wanted, had = config.to_dict(), type(config).from_dict(stored["config"]).to_dict()  # (fields added since: defaults)
    # set by training itself: word_dim from the embeddings, the feature standardisation from the
    # objects, the examples' noise from the training users
    computed = {"word_dim", "feature_shift", "feature_scale", "example_noise"}
    same_config = all(had.get(k) == v for k, v in wanted.items() if k not in computed)
    meta = stored["meta"]
    same_data = (
        list(meta.get("scenes", [])) == scenes
        and sorted(meta.get("split", {}).get("train", [])) == sorted(train_ids)
        and meta.get("seed") == seed
    )
    return path if same_config and same_data else None


@register("NeatNet")
class NeatNetMethod(Method):
    zero_u = False
    MAX_RETRIES = 2

    def __init__(
        self,
        node_masking: bool = False,
        scene_masking: bool = False,
        overrides: dict[str, Any] | None = None,
        seed: int = 0,
        out_dir: str | None = None,
        checkpoint: str | None = None,
        progress: bool = False,
        metrics_every: int = 1,
    ) -> None:
        self.node_masking = node_masking
        self.scene_masking = scene_masking
        self.overrides = dict(overrides or {})
        self.seed = seed
        self.out_dir = out_dir
        self.checkpoint = checkpoint
        self.progress = progress  # a tqdm bar (epoch, loss, lr) while fitting
        self.metrics_every = metrics_every  # epochs between out_dir/metrics.jsonl lines (each flushed)
        self.trained: Any = None  # model.checkpoint.TrainedNeatNet
        self.history: list[dict[str, Any]] = []
        self.retries: list[dict[str, Any]] = []  # diverged trainings, retried with half the learning rate
        self.scenes: dict[str, Scene] = {}
        if checkpoint:
            self._load_checkpoint(checkpoint)

    def config(self) -> dict[str, Any]:
        return {
            "node_masking": self.node_masking,
            "scene_masking": self.scene_masking,
            "overrides": self.overrides,
            "seed": self.seed,
            "out_dir": self.out_dir,
        }

    def build_config(self, kind: SceneKind, arrangements: Mapping[str, int] | None = None) -> NeatNetConfig:
        from model.neatnet import NeatNetConfig  # noqa: PLC0415 keeps torch out of this module's imports

        known = {f.name for f in dataclasses.fields(NeatNetConfig)}
        unknown = set(self.overrides) - known
        if unknown:
            raise ValueError(f"unknown NeatNetConfig fields {sorted(unknown)}; known: {sorted(known)}")
        from model.train import masking_preset  # the masking fields as switches or as rates among the overrides  # noqa: PLC0415 keeps torch out of this module's imports

        return masking_preset(kind, self.node_masking, self.scene_masking, self.overrides, arrangements)

    def fit(self, train: TrainingData) -> None:
        """Train (or, with `out_dir`, pick up this very training's checkpoint: a finished run is
        reused, an interrupted one resumed). If the loss diverges (NaN), retry with the learning
        rate halved, up to `MAX_RETRIES` times; every retry is recorded in `self.retries`."""
        from model.train import TrainConfig  # noqa: PLC0415 keeps torch out of this module's imports
        from model.train import train as run_training  # (`train` is the argument here)  # noqa: PLC0415 keeps torch out of this module's imports

        if train.dataset is None:
            raise ValueError("NeatNet trains from TrainingData.dataset (the dataset format)")
        # the paper's preset for the kind; scenes of both kinds (a new scene predicted from a
        # scene of the other kind) train with the real preset, as model.train.preset_for_scenes
        kind: SceneKind = "abstract" if all(s.kind == "abstract" for s in train.scenes.values()) else "real"
        train_ids = [u.user_id for u in train.users]
        arrangements = Counter(s for u in train.users for s, placed in u.arrangements.items() if placed)
        out_dir = self.out_dir
        for attempt in range(self.MAX_RETRIES + 1):
            config = self.build_config(kind, arrangements)
            try:
                run = TrainConfig(
                    neatnet=config,
                    scenes=list(train.scenes),
                    train_ids=train_ids,
                    seed=self.seed,
                    out_dir=Path(out_dir) if out_dir else None,
                    progress=self.progress,
                    metrics_every=self.metrics_every,
                    resume=_same_training(out_dir, config, list(train.scenes), train_ids, self.seed),
                )
                result = run_training(train.dataset, run)
                break
            except FloatingPointError as exc:
                if attempt == self.MAX_RETRIES:
                    raise
                self.retries.append({"lr": config.lr, "error": str(exc)})
                self.overrides["lr"] = config.lr / 2
                out_dir = str(Path(self.out_dir) / f"lr{config.lr / 2:g}") if self.out_dir else None
        self.trained, self.history, self.scenes = result.model, result.history, dict(train.scenes)
        if result.checkpoint is not None:
            self.checkpoint = str(result.checkpoint)

    def share_from(self, other: NeatNetMethod) -> None:
        """Use another fitted NeatNet's network (NeatNet-No-Prefs next to NeatNet)."""
        self.trained, self.scenes, self.checkpoint = other.trained, other.scenes, other.checkpoint
        self.history = other.history

    def _load_checkpoint(self, path: str) -> None:
        from model.checkpoint import TrainedNeatNet  # noqa: PLC0415 keeps torch out of this module's imports

        self.trained = TrainedNeatNet.from_checkpoint(Path(path))
        self.checkpoint = str(path)

    def _request(self, examples: UserExamples, target: Target) -> tuple[list[Any], list[Any]]:
        scenes = {**self.scenes, **examples.scenes, target.scene.id: target.scene}
        encoded = []
        for scene_id, arrangement in examples.arrangements.items():
            if scene_id not in scenes or not arrangement:
                continue
            placements = [PlacedPose(o, p.x, p.y, p.yaw) for o, p in arrangement.items()]
            encoded.append(Example(scenes[scene_id], placements))
        if not encoded and not self.zero_u:
            raise NotApplicable(f"user {examples.user_id} has no example scene NeatNet knows")
        # the target scene's example objects that are not asked for are what the robot sees
        asked = set(target.object_ids)
        observed = (
            {} if self.zero_u else {o: p for o, p in examples.arrangements.get(target.scene.id, {}).items() if o not in asked}
        )
        return encoded, [Target(target.scene, decoder_objects(target), observed)]

    def predict(self, examples: UserExamples, target: Target) -> dict[str, Pose]:
        return self.predict_many([(examples, target)])[0]

    def predict_many(self, requests: list[tuple[UserExamples, Target]]) -> list[dict[str, Pose]]:
        from model.checkpoint import predict_positions_batch  # noqa: PLC0415 keeps torch out of this module's imports

        if self.trained is None:
            raise RuntimeError("NeatNet is not fitted")
        batch = [self._request(examples, target) for examples, target in requests]
        predicted = predict_positions_batch(self.trained, batch, zero_u=self.zero_u)
        answers = [{o: per_target[0][o] for o in target.object_ids} for (_, target), per_target in zip(requests, predicted)]
        # answers given observed objects keep clear of them (a target with nothing observed, as in
        # the paper's protocol, gets the decoder's own places)
        observing = [i for i, (_, seen) in enumerate(batch) if seen[0].observed] if self.trained.config.keep_clear else []
        kept = kept_clear_many([(requests[i][1].scene, answers[i], batch[i][1][0].observed) for i in observing])
        for i, answer in zip(observing, kept):
            answers[i] = answer
        return answers

    def user_vectors(self, users: list[UserExamples]) -> Any:
        """(n_users, latent_dim) posterior means of the users' preference vectors."""
        any_scene = next(iter(self.scenes.values()))
        return self.trained.user_vectors([self._request(u, Target(any_scene, []))[0] for u in users])

    def state_dict(self) -> dict[str, Any]:
        if self.checkpoint is None:
            raise RuntimeError("fit with out_dir set (or load a checkpoint) to save NeatNet")
        return {"checkpoint": self.checkpoint, "scenes": {s: sc.model_dump_json() for s, sc in self.scenes.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_checkpoint(state["checkpoint"])
        self.scenes = {s: Scene.model_validate_json(js) for s, js in state["scenes"].items()}


@register("NeatNet-No-Prefs")
class NeatNetNoPrefs(NeatNetMethod):
    """The ablation: the test user's preference vector replaced by zero (a neutral user)."""

    zero_u = True
