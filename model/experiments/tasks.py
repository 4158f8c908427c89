"""The paper's four experiments (section 4.4, Tables 1-4) on any study's scenes, run on a seeded
participant split.

1. known-scene: reconstruct each test user's scene from their own example (NeatNet per scene).
2. new-object: each object of each scene (or the chosen `objects`) masked in turn and placed
   from the rest of the user's scene (NeatNet with node masking, per scene).
3. unseen-object: the held-out objects (marked in the scene definition, or `unseen`), dropped
   from all training data, placed from the rest of the user's scene (the same node-masking
   network as new-object: its training data has no held-out object either).
4. new-scene: each scene predicted from the user's other scenes of the same kind, or from all
   their other scenes when it is the only one of its kind (NeatNet with scene masking, trained
   on the scene and those others).

Held-out objects appear only in experiment 3 (as its answer); everywhere else they are left out
of examples, targets and training data. Cells are per test user; a user's error is the mean over
the placed objects of the Euclidean distance (cm) to where the user put them (and, with a truth
sidecar, to the user's noise-free ideal, turned into the proxy rating). `Evaluation.coverage`
records which scenes and objects each experiment ran on and why the others did not.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model.experiments.data import GroundTruth, StudyData
from model.experiments.tables import Table
from model.methods.base import Method, NotApplicable, Pose, Target, TrainingData, UserExamples, get_method
from model.methods.neatnet_methods import NeatNetMethod, NeatNetNoPrefs
from sim_scenes.schema import Scene

EXPERIMENTS = ("known-scene", "new-object", "unseen-object", "new-scene")
NEAT_METHODS: dict[str, type[NeatNetMethod]] = {"NeatNet": NeatNetMethod, "NeatNet-No-Prefs": NeatNetNoPrefs}
NEAT = tuple(NEAT_METHODS)
PAPER_TABLE2 = ("dining", ("cup", "fork", "knife", "plate"))  # the paper's Table 2 columns
PAPER_TABLE4 = ("abstract_1", "abstract_2")  # the paper's Table 4 columns
PAPER_AVERAGES = {"new-object": "Average (paper's 4)", "new-scene": "Average (paper's scenes)"}


@dataclass
class EvalConfig:
    seed: int = 0
    epochs: int | None = None  # NeatNet epochs (None: the paper's 2000)
    neatnet_overrides: dict[str, Any] = field(default_factory=dict)
    population: int = 1000  # Pose-Graph candidates
    experiments: tuple[str, ...] = EXPERIMENTS
    with_neatnet: bool = True
    objects: dict[str, list[str]] | None = None  # new-object: scene -> objects (None: every object of every scene)
    out_dir: Path | None = None  # checkpoints go to out_dir/checkpoints


@dataclass
class Coverage:
    """What one experiment ran on, and for each scene or object it left out, why."""

    ran: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"ran": self.ran, "skipped": self.skipped}


@dataclass
class Request:
    examples: UserExamples
    target: Target
    own: dict[str, Pose]  # where the user put the target objects
    ideal: dict[str, Pose] | None = None  # the user's noise-free ideal, if the truth sidecar has it


@dataclass
class Figure:
    """One test user's arrangement next to methods' predictions (for the appendix-style figure)."""

    title: str
    scene_id: str
    user_id: str
    panels: dict[str, dict[str, Pose]]  # panel title -> object id -> pose
    highlight: list[str] = field(default_factory=list)  # objects that were predicted
    reference: dict[str, Pose] = field(default_factory=dict)  # where the predicted objects belong
    reference_label: str = ""  # "ideal" (ground truth) or "own arrangement"
    errors_cm: dict[str, float] = field(default_factory=dict)  # panel -> error of its predicted objects


class Evaluation:
    def __init__(self, study: StudyData, truth: GroundTruth | None = None, config: EvalConfig | None = None) -> None:
        self.study, self.truth, self.config = study, truth, config or EvalConfig()
        self.tables: list[Table] = []
        self.coverage: dict[str, Coverage] = {}
        self.figures: list[Figure] = []
        self.user_spaces: dict[str, dict[str, Any]] = {}
        self.checkpoints: dict[str, str] = {}
        self.neatnet_retries: dict[str, list[dict[str, Any]]] = {}  # tag -> diverged attempts (lr, error)
        self.timings: dict[str, float] = {}
        # Methods fitted on the same scenes (and, for NeatNet, the same masking) see the same
        # training data in every experiment: fitted once.
        self._fitted: dict[tuple, Method] = {}
        self._ideals: dict[str, dict[str, np.ndarray]] = {}  # scene id -> population ideals (truth only)

    @property
    def scene_ids(self) -> list[str]:
        return list(self.study.dataset.study.scenes)

    # --- running ------------------------------------------------------------------------------

    def run(self) -> list[Table]:
        runners = {
            "known-scene": self.known_scene,
            "new-object": self.new_object,
            "unseen-object": self.unseen_object,
            "new-scene": self.new_scene,
        }
        for key in self.config.experiments:
            start = time.perf_counter()
            coverage = self.coverage[key] = Coverage()
            table = runners[key](coverage)
            self.timings[f"experiment {key}"] = time.perf_counter() - start
            if table is not None:
                self.tables.append(table)
        return self.tables

    def coverage_lines(self) -> list[str]:
        """For people: which experiments ran on which scenes, and why anything did not."""
        lines = []
        for key, coverage in self.coverage.items():
            ran = f"ran on {len(coverage.ran)}: {', '.join(coverage.ran)}" if coverage.ran else "did not run"
            lines.append(f"{key}: {ran}")
            lines += [f"  skipped {item}: {why}" for item, why in coverage.skipped.items()]
        return lines

    def fit(self, names: list[str], train: TrainingData, tag: str, **neatnet: Any) -> dict[str, Method]:
        """Fit the methods on `train`; NeatNet-No-Prefs shares NeatNet's network (one training)."""
        methods: dict[str, Method] = {}
        scenes = tuple(train.scenes)
        # NeatNet trains first whatever the table order, so timings and checkpoints are under its name.
        for name in sorted(names, key=lambda n: n != "NeatNet"):
            if name in NEAT and not self.config.with_neatnet:
                continue
            key = (name, scenes, tuple(sorted(neatnet.items())) if name in NEAT else ())
            start = time.perf_counter()
            if key in self._fitted:
                method = self._fitted[key]
            elif name in NEAT:
                neat = NEAT_METHODS[name](
                    seed=self.config.seed, overrides=self._neatnet_overrides(), out_dir=self._checkpoint_dir(tag), **neatnet
                )
                shared = self._fitted.get(("NeatNet", scenes, key[2]))  # only ever a NeatNetMethod
                if isinstance(shared, NeatNetMethod):
                    neat.share_from(shared)
                else:
                    neat.fit(train)
                    if neat.checkpoint:
                        self.checkpoints[tag] = neat.checkpoint
                    if neat.retries:
                        self.neatnet_retries[tag] = neat.retries
                method = neat
            else:
                kwargs = {"population": self.config.population} if name == "Pose-Graph" else {}
                if name in ("Random-Position", "Mean-With-Offset", "Random-User", "Pose-Graph"):
                    kwargs["seed"] = self.config.seed
                method = get_method(name, **kwargs)
                method.fit(train)
            self._fitted[key] = method
            self.timings[f"fit {name} [{tag}]"] = self.timings.get(f"fit {name} [{tag}]", 0.0) + time.perf_counter() - start
            methods[name] = method
        return {name: methods[name] for name in names if name in methods}  # the table's row order

    def _neatnet_overrides(self) -> dict[str, Any]:
        overrides = dict(self.config.neatnet_overrides)
        if self.config.epochs is not None:
            overrides["epochs"] = self.config.epochs
        return overrides

    def _checkpoint_dir(self, tag: str) -> str | None:
        return str(self.config.out_dir / "checkpoints" / tag) if self.config.out_dir else None

    def score(
        self, table: Table, column: str, methods: dict[str, Method], requests: list[Request], whole_scene: bool = False
    ) -> dict[str, list]:
        """Fill one column for every method; returns each method's predictions (for figures).
        `whole_scene`: the methods lay out whole scenes, so the error against the closest
        participant's ideal says whether the arrangement is tidy for anybody (for one object it
        would say little: a single object is nearly always close to somebody's spot for it)."""
        predictions: dict[str, list] = {}
        for name, method in methods.items():
            cell = table.cell(name, column)
            start = time.perf_counter()
            try:
                predicted = method.predict_many([(r.examples, r.target) for r in requests])
            except NotApplicable as exc:
                cell.note = str(exc)
                continue
            finally:
                key = f"predict {name}"
                self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - start
            predictions[name] = predicted
            cell.users = [r.examples.user_id for r in requests]
            cell.values["error_cm"] = [_error_cm(p, r.own) for p, r in zip(predicted, requests)]
            ideals = [r.ideal for r in requests if r.ideal is not None]
            if len(ideals) == len(requests) and self.truth is not None:
                ideal = [_error_cm(p, i) for p, i in zip(predicted, ideals)]
                cell.values["ideal_error_cm"] = ideal
                cell.values["proxy_rating"] = [self.truth.rating(e) for e in ideal]
                if whole_scene:
                    cell.values["nearest_ideal_error_cm"] = [
                        self.nearest_ideal_error_cm(r.target.scene, p) for p, r in zip(predicted, requests)
                    ]
        return predictions

    def population_ideals(self, scene: Scene) -> dict[str, np.ndarray]:
        """object id -> [participants, 2] every participant's ideal position (NaN if none)."""
        if scene.id not in self._ideals:
            assert self.truth is not None
            ideals = [self.truth.ideal(u, scene) or {} for u in self.study.users]
            self._ideals[scene.id] = {
                o: np.array([[i[o].x, i[o].y] if o in i else [np.nan, np.nan] for i in ideals]) for o in scene.object_ids
            }
        return self._ideals[scene.id]

    def nearest_ideal_error_cm(self, scene: Scene, predicted: dict[str, Pose]) -> float:
        """Error against the participant whose ideal is closest: is the prediction tidy for anyone?
        Separates "tidy but not personalised" (Pose-Graph) from "not tidy" (a blend of modes)."""
        ideals = self.population_ideals(scene)
        distances = np.stack([np.linalg.norm(ideals[o] - [p.x, p.y], axis=1) for o, p in predicted.items()])
        return float(100.0 * np.nanmin(distances.mean(axis=0)))

    def request(self, examples: UserExamples, target: Target, own_user: UserExamples | None = None) -> Request:
        own = (own_user or examples).arrangements[target.scene.id]
        ideal = None
        if self.truth is not None:
            full = self.truth.ideal(examples.user_id, target.scene)
            ideal = {o: full[o] for o in target.object_ids} if full and all(o in full for o in target.object_ids) else None
        return Request(examples, target, {o: own[o] for o in target.object_ids}, ideal)

    def _usable(
        self, scene_ids: list[str], coverage: Coverage, label: str | None = None, with_held_out: bool = False
    ) -> list[UserExamples] | None:
        """The test users who submitted these scenes, or None (reason recorded) when training or
        test users are missing."""
        label = label or scene_ids[0]
        if not self.study.training(scene_ids).users:
            coverage.skipped[label] = f"no training user submitted {' and '.join(scene_ids)}"
            return None
        users = self.study.test_users(scene_ids, with_held_out=with_held_out)
        if not users:
            coverage.skipped[label] = f"no test user submitted {' and '.join(scene_ids)}"
            return None
        return users

    @staticmethod
    def _placed(scene_id: str, objects: list[str], users: list[UserExamples], coverage: Coverage) -> list[str]:
        """The objects some test user placed (the others are recorded as skipped)."""
        placed = [o for o in objects if any(o in u.arrangements[scene_id] for u in users)]
        coverage.skipped.update({f"{scene_id}: {o}": "no test user placed it" for o in objects if o not in placed})
        return placed

    # --- the four experiments -----------------------------------------------------------------

    def known_scene(self, coverage: Coverage) -> Table | None:
        names = ["Mean-Position", "NeatNet-No-Prefs", "Pose-Graph", "Positive-Example", "NeatNet", "Random-Position"]
        runnable = {s: u for s in self.scene_ids if (u := self._usable([s], coverage)) is not None}
        if not runnable:
            return None
        scenes = list(runnable)
        table = Table(
            "known-scene", "Table 1: tidying a known scene", scenes, average_columns={"Average": scenes}, paper_rows=names[:5]
        )
        table.notes.append(
            "Positive-Example copies the user's own example, so its error against that same "
            "arrangement is 0 by construction; the ideal error (ground truth) is the fair measure."
        )
        for scene_id, users in runnable.items():
            scene = self.study.scenes[scene_id]
            methods = self.fit(names, self.study.training([scene_id]), f"known-scene_{scene_id}")
            requests = [self.request(u.only([scene_id]), Target(scene, sorted(u.arrangements[scene_id]))) for u in users]
            predictions = self.score(table, scene_id, methods, requests, whole_scene=True)
            self._figure(f"Known scene {scene_id}", requests, predictions, ["Positive-Example", "NeatNet", "Pose-Graph"])
            if isinstance(neat := methods.get("NeatNet"), NeatNetMethod):
                self._user_space(f"known-scene_{scene_id}", neat, [scene_id])
            coverage.ran.append(scene_id)
        return table

    def new_object_choice(self, coverage: Coverage) -> dict[str, list[str]]:
        """Scene -> the objects to mask in turn: the chosen ones, else every object that is not
        held out, in scenes with at least one other object to place it from."""
        chosen = self.config.objects
        out = {}
        for scene_id in list(chosen) if chosen is not None else self.scene_ids:
            scene = self.study.scenes[scene_id]
            visible = [o.id for o in scene.objects if not o.held_out]
            if len(visible) < 2:
                coverage.skipped[scene_id] = "fewer than two objects that are not held out: nothing to place one from"
                continue
            out[scene_id] = [o for o in visible if chosen is None or o in chosen[scene_id]]
        return out

    def new_object(self, coverage: Coverage) -> Table | None:
        names = [
            "Random-Position",
            "NeatNet-No-Prefs",
            "Mean-Position",
            "NeatNet",
            "Mean-With-Offset",
            "Nearest-Neighbour",
            "Weighted-kNN-Regression",
            "Pose-Graph",
        ]
        runnable = {}
        for scene_id, objects in self.new_object_choice(coverage).items():
            users = self._usable([scene_id], coverage)
            if users is not None:
                runnable[scene_id] = (self._placed(scene_id, objects, users, coverage), users)
        runnable = {s: (objects, users) for s, (objects, users) in runnable.items() if objects}
        if not runnable:
            return None
        columns = [f"{s}: {o}" for s, (objects, _) in runnable.items() for o in objects]
        averages = {}
        paper_scene, paper_objects = PAPER_TABLE2
        paper = [f"{paper_scene}: {o}" for o in paper_objects]
        if all(c in columns for c in paper):
            averages[PAPER_AVERAGES["new-object"]] = paper
        if len(runnable) > 1:
            averages.update({f"Average ({s})": [c for c in columns if c.startswith(f"{s}: ")] for s in runnable})
        averages["Average (all)"] = columns
        table = Table("new-object", "Table 2: placing a new object", columns, average_columns=averages, paper_rows=names[:4])
        for scene_id, (objects, users) in runnable.items():
            scene = self.study.scenes[scene_id]
            methods = self.fit(names, self.study.training([scene_id]), f"new-object_{scene_id}", node_masking=True)
            pictured = paper_objects[0] if scene_id == paper_scene and paper_objects[0] in objects else objects[0]
            for object_id in objects:
                placed = [u for u in users if object_id in u.arrangements[scene_id]]
                requests = [
                    self.request(u.only([scene_id]).without(scene_id, [object_id]), Target(scene, [object_id]), u) for u in placed
                ]
                predictions = self.score(table, f"{scene_id}: {object_id}", methods, requests)
                if object_id == pictured:
                    self._figure(
                        f"New object {object_id} ({scene_id})",
                        requests,
                        predictions,
                        ["Mean-Position", "NeatNet-No-Prefs", "NeatNet"],
                        context=True,
                    )
            coverage.ran.append(f"{scene_id} ({len(objects)} objects)")
        return table

    def unseen_object(self, coverage: Coverage) -> Table | None:
        held = {s: [o.id for o in self.study.scenes[s].objects if o.held_out] for s in self.scene_ids}
        held = {s: objects for s, objects in held.items() if objects}
        if not held:
            coverage.skipped["all scenes"] = (
                "no held-out objects: mark objects `held_out: true` in the scene definition or pass --unseen scene:object"
            )
            return None
        names = ["Mean-With-Offset", "Nearest-Neighbour", "Weighted-kNN-Regression", "NeatNet", "Random-Position"]
        runnable = {s: (o, u) for s, o in held.items() if (u := self._usable([s], coverage, with_held_out=True)) is not None}
        runnable = {s: (placed_ids, u) for s, (o, u) in runnable.items() if (placed_ids := self._placed(s, o, u, coverage))}
        if not runnable:
            return None
        columns = [f"{s}: {o}" for s, (objects, _) in runnable.items() for o in objects]
        table = Table(
            "unseen-object",
            "Table 3: placing an object unseen during training",
            columns,
            average_columns={"Average": columns},
            paper_rows=names[:4],
        )
        for scene_id, (objects, users) in runnable.items():
            scene = self.study.scenes[scene_id]
            methods = self.fit(names, self.study.training([scene_id]), f"unseen-object_{scene_id}", node_masking=True)
            for object_id in objects:
                placed = [u for u in users if object_id in u.arrangements[scene_id]]
                requests = [
                    self.request(u.only([scene_id]).without(scene_id, [object_id]), Target(scene, [object_id]), u) for u in placed
                ]
                predictions = self.score(table, f"{scene_id}: {object_id}", methods, requests)
                self._figure(
                    f"Unseen object {object_id} ({scene_id})",
                    requests,
                    predictions,
                    ["Nearest-Neighbour", "NeatNet"],
                    context=True,
                )
                coverage.ran.append(f"{scene_id}: {object_id}")
        return table

    def new_scene_sources(self, coverage: Coverage) -> dict[str, list[str]]:
        """Target scene -> the scenes it is predicted from: the study's other scenes of its kind, or
        all its other scenes when it is the only one of its kind."""
        sources = {}
        for scene_id in self.scene_ids:
            others = [s for s in self.scene_ids if s != scene_id]
            if not others:
                coverage.skipped[scene_id] = "the study has no other scene to predict it from"
                continue
            kind = self.study.scenes[scene_id].kind
            sources[scene_id] = [s for s in others if self.study.scenes[s].kind == kind] or others
        return sources

    def new_scene(self, coverage: Coverage) -> Table | None:
        names = ["Mean-Position", "Random-User", "kNN-Scene-Projection", "NeatNet", "NeatNet-No-Prefs", "Pose-Graph"]
        runnable: dict[str, tuple[list[str], list[UserExamples]]] = {}
        for target_id, sources in self.new_scene_sources(coverage).items():
            training = self.study.training([target_id, *sources])
            users = [u for u in self.study.test_users([target_id]) if any(s in u.arrangements for s in sources)]
            if not any(target_id in u.arrangements for u in training.users):
                coverage.skipped[target_id] = f"no training user submitted {target_id}"
            elif not users:
                coverage.skipped[target_id] = f"no test user submitted {target_id} and one of {', '.join(sources)}"
            else:
                runnable[target_id] = (sources, users)
        if not runnable:
            return None
        columns = list(runnable)
        averages = {"Average": columns}
        if all(s in columns for s in PAPER_TABLE4) and len(columns) > len(PAPER_TABLE4):
            averages[PAPER_AVERAGES["new-scene"]] = list(PAPER_TABLE4)
        table = Table(
            "new-scene",
            "Table 4: arranging a new scene from the user's other scenes",
            columns,
            average_columns=averages,
            paper_rows=names[:4],
        )
        for target_id, (sources, users) in runnable.items():
            scene_set = sorted([target_id, *sources], key=self.scene_ids.index)
            tag = "new-scene_" + "+".join(scene_set)
            methods = self.fit(names, self.study.training(scene_set), tag, scene_masking=True)
            requests = [
                self.request(u.only(sources), Target(self.study.scenes[target_id], sorted(u.arrangements[target_id])), u)
                for u in users
            ]
            predictions = self.score(table, target_id, methods, requests, whole_scene=True)
            self._figure(
                f"New scene {target_id} from {'+'.join(sources)}", requests, predictions, ["kNN-Scene-Projection", "NeatNet"]
            )
            if isinstance(neat := methods.get("NeatNet"), NeatNetMethod) and tag not in self.user_spaces:
                self._user_space(tag, neat, scene_set)
            coverage.ran.append(f"{target_id} from {', '.join(sources)}")
        return table

    # --- material for figures -----------------------------------------------------------------

    def _figure(
        self, title: str, requests: list[Request], predictions: dict[str, list], shown: list[str], context: bool = False
    ) -> None:
        """The first test user's arrangement, their ideal and the `shown` methods side by side; each
        method panel is titled with its error against the ideal (or the user's own arrangement)."""
        if not requests:
            return
        request = requests[0]
        scene_id = request.target.scene.id
        background = request.examples.arrangements.get(scene_id, {}) if context else {}
        reference = request.ideal if request.ideal is not None else request.own
        figure = Figure(
            title,
            scene_id,
            request.examples.user_id,
            {"User's arrangement": {**background, **request.own}},
            list(request.target.object_ids),
            dict(reference),
            "ideal" if request.ideal is not None else "own arrangement",
        )
        if request.ideal is not None:
            figure.panels["User's ideal (ground truth)"] = {**background, **request.ideal}
            figure.errors_cm["User's arrangement"] = _error_cm(request.own, request.ideal)
        for name in shown:
            if name in predictions:
                figure.panels[name] = {**background, **predictions[name][0]}
                figure.errors_cm[name] = _error_cm(predictions[name][0], reference)
        self.figures.append(figure)

    def _user_space(self, tag: str, neatnet: NeatNetMethod, scene_ids: list[str]) -> None:
        """Every user's preference vector (first two dims), coloured by the labels that shape the scene."""
        scene = self.study.scenes[scene_ids[0]]
        users = [u.only(scene_ids) for u in self.study.users.values()]
        users = [u for u in users if len(u.arrangements) == len(scene_ids)]
        if not users:
            return
        vectors = np.asarray(neatnet.user_vectors(users), dtype=float)
        self.user_spaces[tag] = {
            "scene": scene.id,
            "users": [u.user_id for u in users],
            "vectors": vectors.tolist(),
            "labels": [self.truth.label(u.user_id, scene) if self.truth else None for u in users],
            "split": ["test" if u.user_id in self.study.test_ids else "train" for u in users],
        }


def _error_cm(predicted: dict[str, Pose], truth: dict[str, Pose]) -> float:
    return float(np.mean([100.0 * predicted[o].distance(truth[o]) for o in truth]))
