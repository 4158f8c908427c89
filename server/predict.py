"""Personalised arrangements on request: a user's examples + objects to place -> a pose per object,
from the study's active model (or any fitted method by name).

The hot path (measured in benchmarks/bench_predict.py) keeps per-request work small. The event loop
only parses the body and awaits; `PredictionService` does the rest on one thread, in batches: it
takes every waiting request (opportunistic: no waiting for a batch to fill, so a lone request is
not delayed; but when the queue runs empty it yields the GIL once to the event loop, which may be
parsing requests that arrived together, and takes those too: `_drain`), and
- does their database part in one session: one key check per distinct key, one active-version
  lookup per distinct (study, method), with prebuilt Core queries (a model swap takes effect with
  the next batch); the study is read as (id, name) and its pinned scenes as (pk, scene id), cached
  for 2 s; scene definitions are immutable per pk, so they are parsed once and cached;
- runs one `predict_many` per method for all of them (20 small forward passes become one;
  NeatNet's fit of each user to their examples is cached by the loaded model, per content of the
  examples: model/checkpoint.py FitCache, so a version swap starts with empty caches);
- wakes the event loop once for the whole batch.
One thread, not one per stage: on this machine every cross-thread hand-over (a futex wake, a
write to the loop's wake-up fd) cost more than the work handed over. A slow method (Pose-Graph)
delays the requests batched with it; more processes (`tidysim serve --workers N`) serve more.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading
import time
from collections.abc import Hashable, MutableMapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, cast

from cachetools import LRUCache
from sqlalchemy import select
from sqlalchemy.orm import Session

from model.embeddings import Approximation, NameEmbedder, OutOfVocabularyError, get_embedder
from model.methods.base import Method, NotApplicable, Pose, Target, UserExamples, target_from_names
from model.placement import half_extents
from server import crud, model_registry
from server import models as m
from server.schemas import ObjectIn, PredictIn, PredictOut, TargetIn
from sim_scenes.schema import Scene, Surface, slugify

MAX_BATCH = 64

Loc = tuple[str | int, ...]  # where in the request body (crud.InvalidInput's loc)


@dataclass(frozen=True)
class StudyRef:
    """What prediction needs of a study: no relationships loaded."""

    id: int
    name: str
    pinned: dict[str, int]  # scene id -> scene definition pk


def study_ref(session: Session, name: str, cache: MutableMapping[str, StudyRef] | None = None) -> StudyRef:
    """The study's id and pinned scenes, kept in `cache` for a moment (LoadedModels.studies, a
    cachetools TTLCache: model_registry.STUDY_CACHE_SECONDS); the active model is not cached."""
    ref = cache.get(name) if cache is not None else None
    if ref is None:
        ref = _read_study_ref(session, name)
        if cache is not None:
            cache[name] = ref
    return ref


def _read_study_ref(session: Session, name: str) -> StudyRef:
    row = session.execute(select(m.Study.id, m.Study.name).where(m.Study.name == name, m.Study.status != crud.IMPORTING)).first()
    if row is None:
        raise crud.NotFound(f"no study named {name!r}")
    pinned = session.execute(
        select(m.SceneDefinition.scene_id, m.SceneDefinition.id)
        .join(m.StudyScene, m.StudyScene.scene_pk == m.SceneDefinition.id)
        .where(m.StudyScene.study_id == row.id)
    ).all()
    return StudyRef(row.id, row.name, {scene_id: pk for scene_id, pk in pinned})


def pinned_scene(session: Session, pk: int, cache: dict[int, Scene]) -> Scene:
    """A scene definition by pk (rows are never changed: a new version gets a new pk)."""
    scene = cache.get(pk)
    if scene is None:
        definition = session.scalar(select(m.SceneDefinition.definition).where(m.SceneDefinition.id == pk))
        scene = cache[pk] = Scene.model_validate(definition)
    return scene


def scene_for(session: Session, study: StudyRef, scene_id: str, loc: Loc, cache: dict[int, Scene] | None = None) -> Scene:
    """A scene as the study pinned it, else from the catalogue."""
    if scene_id in study.pinned:
        return pinned_scene(session, study.pinned[scene_id], {} if cache is None else cache)
    try:
        return crud.catalogue_scene(session, scene_id)
    except crud.NotFound as exc:
        raise crud.InvalidInput(loc, str(exc)) from None


TARGET_SCENE = "request-target"  # ids of the scenes sent inline (never mixed with stored ones: see inline_scene)


def example_scene_id(i: int) -> str:
    return f"request-example-{i + 1}"


def request_examples(session: Session, study: StudyRef, body: PredictIn, scenes: dict[int, Scene] | None = None) -> UserExamples:
    if body.participant_id is not None and body.examples is not None:
        raise crud.InvalidInput(("body", "examples"), "give either participant_id or examples, not both")
    if body.participant_id is not None:
        participant = crud.get_participant(session, crud.get_study(session, study.name), body.participant_id)
        arrangements = {}
        for a in participant.arrangements:
            if a.state == "submitted":
                placements = session.scalars(select(m.PlacementRow).where(m.PlacementRow.arrangement_id == a.id)).all()
                arrangements[a.scene.scene_id] = {p.object_id: Pose(p.x, p.y, p.yaw) for p in placements if p.placed}
        return UserExamples(participant.public_id, arrangements)
    examples = UserExamples("request")
    for i, example in enumerate(body.examples or []):
        loc: Loc = ("body", "examples", i)
        if example.objects is not None:
            scene_id = example_scene_id(i)
            scene, observed = inline_scene(scene_id, example.objects, example.surface, (*loc, "objects"))
            examples.scenes[scene_id], examples.arrangements[scene_id] = scene, observed
            continue
        # ExampleIn refuses an example with neither objects nor scene + placements
        assert example.scene is not None and example.placements is not None
        scene = scene_for(session, study, example.scene, (*loc, "scene"), scenes)
        if example.scene in examples.arrangements:
            raise crud.InvalidInput((*loc, "scene"), f"scene {example.scene!r} appears twice in the examples")
        crud.validate_placements(scene, example.placements, require_all=False)
        examples.arrangements[example.scene] = {p.object: Pose(p.x, p.y, p.yaw) for p in example.placements if p.placed}
    return examples


def target_of(
    session: Session, study: StudyRef, target: TargetIn, scenes: dict[int, Scene] | None = None
) -> tuple[Target, dict[str, Pose]]:
    """(what to predict, the target's observed objects: object id -> pose)."""

    loc: Loc = ("body", "target")
    if (target.scene is None) == (target.objects is None):
        raise crud.InvalidInput(loc, "give exactly one of target.scene or target.objects")
    if target.scene is not None:
        if target.surface is not None:
            raise crud.InvalidInput((*loc, "surface"), "a stored scene has its own surface; surface goes with target.objects")
        scene = scene_for(session, study, target.scene, (*loc, "scene"), scenes)
        observed: dict[str, Pose] = {}
        if target.placements is not None:
            first: dict[str, int] = {}
            for i, p in enumerate(target.placements):
                if first.setdefault(p.object, i) != i:
                    raise crud.InvalidInput((*loc, "placements", i, "object"), f"object {p.object!r} appears twice")
            observed = on_surface(
                scene,
                {p.object: Pose(p.x, p.y, p.yaw) for p in target.placements if p.placed},
                {p.object: i for i, p in enumerate(target.placements)},
                (*loc, "placements"),
            )
    else:
        if target.placements is not None:
            raise crud.InvalidInput((*loc, "placements"), "placements go with target.scene; give objects x and y instead")
        assert target.objects is not None  # (exactly one of scene and objects: checked above)
        scene, observed = inline_scene(TARGET_SCENE, target.objects, target.surface, (*loc, "objects"))
        objects_fit(scene, (*loc, "objects"))
    asked = [o for o in scene.object_ids if o not in observed]
    if not asked:
        raise crud.InvalidInput(loc, "every object of the target is observed: nothing to predict")
    return Target(scene, asked), observed


def inline_scene(
    scene_id: str, objects: Sequence[ObjectIn], surface: tuple[float, float] | None, loc: Loc
) -> tuple[Scene, dict[str, Pose]]:
    """A scene sent by name (+ sizes, surface) and its observed objects (object id -> pose). Object
    ids are slugs of the names; the names are kept. Inline scene ids start with "request-": a
    stored scene with such an id would be shadowed inside this request only."""

    names = tuple(o.name.strip() for o in objects)
    twice = duplicate_name(names)
    if twice is not None:
        i, first = twice
        raise crud.InvalidInput((*loc, i, "name"), f"object {names[i]!r} appears twice (as {names[first]!r}, object {first})")
    sizes = tuple(tuple(o.size) if o.size else (0.1, 0.1, 0.1) for o in objects)
    scene = named_scene(scene_id, names, sizes, tuple(surface) if surface else None)
    ids = scene.object_ids
    # o.observed: ObjectIn has both x and y or neither
    observed = {ids[i]: Pose(o.x, o.y, o.yaw) for i, o in enumerate(objects) if o.x is not None and o.y is not None}
    return scene, on_surface(scene, observed, None, loc)


@lru_cache(maxsize=1024)
def duplicate_name(names: tuple[str, ...]) -> tuple[int, int] | None:
    """(i, first) for the first name whose object id (its slug) an earlier name `first` has; None
    if the ids are distinct. Cached: a robot sends the same names again and again."""
    ids: dict[str, int] = {}
    for i, name in enumerate(names):
        first = ids.setdefault(slugify(name) or f"object_{i}", i)
        if first != i:
            return i, first
    return None


def on_surface(scene: Scene, observed: dict[str, Pose], index: dict[str, int] | None, loc: Loc) -> dict[str, Pose]:
    """The observed poses, checked: objects of the scene, each on the surface. `index`: where
    each object was given (None: at its place in the scene)."""
    known = scene.objects_by_id
    half_w, half_d = scene.surface.width / 2 + 1e-9, scene.surface.depth / 2 + 1e-9  # Surface.contains
    for object_id, pose in observed.items():
        if object_id in known and abs(pose.x) <= half_w and abs(pose.y) <= half_d:
            continue
        if object_id not in known:  # (only given with an index: an inline scene's observed are its own objects)
            at: Loc = (index[object_id],) if index is not None else ()
            raise crud.InvalidInput((*loc, *at, "object"), f"object {object_id!r} is not in scene {scene.id!r}")
        where = index[object_id] if index is not None else list(known).index(object_id)
        if not scene.surface.contains(pose.x, pose.y):
            raise crud.InvalidInput(
                (*loc, where, "x" if abs(pose.x) > scene.surface.width / 2 else "y"),
                f"object {object_id!r} at ({pose.x:.3f}, {pose.y:.3f}) lies outside the surface "
                f"(|x| <= {scene.surface.width / 2:g}, |y| <= {scene.surface.depth / 2:g})",
            )
    return observed


def objects_fit(scene: Scene, loc: Loc) -> None:
    """A 422 when the scene's objects cannot all lie on its surface: one whose footprint fits in
    neither orientation, or footprints whose total area exceeds the surface's."""
    problem = misfit(scene.surface.width, scene.surface.depth, tuple((o.name, o.size[0], o.size[1]) for o in scene.objects))
    if problem is not None:
        where, message = problem
        raise crud.InvalidInput(loc if where is None else (*loc, where, "size"), message)


@lru_cache(maxsize=1024)
def misfit(width: float, depth: float, footprints: tuple[tuple[str, float, float], ...]) -> tuple[int | None, str] | None:
    """What objects_fit refuses (the object's index or None for the total, the message), or None.
    Cached: it depends on the sizes alone, which a robot sends again and again."""
    for i, (name, w, d) in enumerate(footprints):
        if not ((w <= width + 1e-9 and d <= depth + 1e-9) or (d <= width + 1e-9 and w <= depth + 1e-9)):
            return i, (
                f"object {name!r} ({w:g} x {d:g} m) does not fit on the {width:g} x {depth:g} m surface in either orientation"
            )
    area = sum(w * d for _, w, d in footprints)
    if area > width * depth + 1e-12:
        return None, (
            f"the objects cannot all fit on the surface: their footprints total {area:.3g} m^2, the {width:g} x "
            f"{depth:g} m surface has {width * depth:.3g} m^2; send the real surface size or fewer objects"
        )
    return None


def kept_on_surface(size: tuple, x: float, y: float, yaw: float, surface: Surface) -> tuple[float, float, float]:
    """(x, y, yaw) moved the least so that the footprint lies on the surface: at the predicted yaw
    if it fits there, else at the nearest quarter turn at which it does (objects_fit checked one does)."""
    half_w, half_d = surface.width / 2, surface.depth / 2
    hx, hy = half_extents(size, yaw)
    if hx > half_w + 1e-9 or hy > half_d + 1e-9:
        quarter = round(yaw / (math.pi / 2)) * (math.pi / 2)
        turns = sorted((quarter + k * math.pi / 2 for k in (-1, 0, 1, 2)), key=lambda a: abs(a - yaw))
        for turn in turns:
            ex, ey = half_extents(size, turn)
            if ex <= half_w + 1e-9 and ey <= half_d + 1e-9:
                yaw, hx, hy = math.atan2(math.sin(turn), math.cos(turn)), ex, ey
                break
    x = min(max(x, -half_w + hx), half_w - hx) if hx <= half_w else 0.0
    y = min(max(y, -half_d + hy), half_d - hy) if hy <= half_d else 0.0
    return x, y, yaw


Renamed = dict[str, tuple[str, str]]  # a trained scene's object id -> the inline object's id and name
SceneMatch = tuple[Scene, dict[str, str], Renamed]  # scene_match's


def stored_match(
    target: Target, observed: dict[str, Pose], candidates: dict[str, Scene], cache: bool = False
) -> tuple[Target, dict[str, Pose], Renamed] | None:
    """An inline target whose object names (ignoring case) and surface are those of a scene the
    model was trained on, as that scene: (the Target, the observed poses by its object ids, its
    object id -> the inline object's id and name); None if no scene matches. `cache`: the
    candidates are a loaded model's own (they never change), so the match of the target's scene
    (scenes are immutable) is kept."""

    scene = target.scene
    key = (id(candidates), id(scene))
    with _MATCH_LOCK:
        hit = _MATCHES.get(key) if cache else None
    if hit is not None and hit[0] is candidates and hit[1] is scene:
        found = hit[2]
    else:
        found = scene_match(scene, candidates)
        if cache:
            with _MATCH_LOCK:
                _MATCHES[key] = (candidates, scene, found)  # (holding both: their ids are not reused meanwhile)
    if found is None:
        return None
    stored, stored_id, renamed = found
    return (
        Target(stored, [stored_id[o] for o in target.object_ids]),
        {stored_id[o]: pose for o, pose in observed.items()},
        renamed,
    )


# stored_match's, by (candidates, scene)
_MATCHES: LRUCache[tuple[int, int], tuple[dict[str, Scene], Scene, SceneMatch | None]] = LRUCache(maxsize=1024)
_MATCH_LOCK = threading.Lock()


def scene_match(scene: Scene, candidates: dict[str, Scene]) -> SceneMatch | None:
    """The candidate that `scene` is (stored_match), its object id of each of the scene's objects,
    and its object id -> the scene's object id and name; None if none is."""
    names = sorted(o.name.strip().casefold() for o in scene.objects)
    for stored in candidates.values():
        if (
            abs(stored.surface.width - scene.surface.width) > 1e-6
            or abs(stored.surface.depth - scene.surface.depth) > 1e-6
            or stored.kind != "real"
            or sorted(o.name.strip().casefold() for o in stored.objects) != names
        ):
            continue
        by_name = {o.name.strip().casefold(): o for o in stored.objects}
        stored_id = {o.id: by_name[o.name.strip().casefold()].id for o in scene.objects}
        return stored, stored_id, {stored_id[o.id]: (o.id, o.name) for o in scene.objects}
    return None


def trained_scenes(
    session: Session, study: StudyRef, version: model_registry.VersionRef, method: Method, cache: dict[int, Scene] | None
) -> dict[str, Scene]:
    """The scenes the version was fitted on: the method's own definitions where it keeps them
    (NeatNet, kNN-Scene-Projection), else the study's definitions of the version's scenes (of all
    the study's scenes for a version registered without its scene list)."""
    own = getattr(method, "scenes", None)
    if isinstance(own, dict) and own:
        return own
    scenes = {}
    for scene_id in version.scenes or study.pinned:
        try:
            scenes[scene_id] = scene_for(session, study, scene_id, ("body", "target"), cache)
        except crud.InvalidInput:  # a scene gone from the catalogue since: nothing to match
            continue
    return scenes


def embedding_source(method: Method) -> str | None:
    """The word vectors the method was trained with (a NeatNet version's checkpoint names them);
    None: the configured ones, which the baselines use."""
    words = getattr(getattr(method, "trained", None), "words", None)
    return getattr(words, "source", None)


@lru_cache(maxsize=1024)
def named_scene(scene_id: str, names: tuple[str, ...], sizes: tuple, surface: tuple[float, float] | None) -> Scene:
    """The real scene of these named objects. Cached: a robot asks about the same objects again and
    again, and building the validated Scene was a tenth of a request's CPU. Scenes are immutable."""

    surface_ = Surface(width=surface[0], depth=surface[1]) if surface else None
    return target_from_names(list(names), list(sizes), surface_, scene_id=scene_id).scene


def approximated_names(target: Target, examples: UserExamples, body: PredictIn, source: str | None = None) -> list[Approximation]:
    """The names of real objects in the request embedded by a fallback by the embedder of `source`
    (the model version's, `embedding_source`; None: the configured one); a name with no usable
    word at all is a 422 naming where it was given."""

    where: dict[str, tuple] = {}
    if target.scene.kind == "real":
        for j, o in enumerate(target.scene.objects):
            where.setdefault(
                o.name, ("body", "target", "objects", j, "name") if body.target.objects else ("body", "target", "scene")
            )
    for i, example in enumerate(body.examples or []):
        scene = examples.scenes.get(example_scene_id(i))
        for j, o in enumerate(scene.objects if scene is not None else []):
            where.setdefault(o.name, ("body", "examples", i, "objects", j, "name"))
    if not where:
        return []
    try:
        # An embedder is hashable (by identity), but mypy takes no Protocol's instance for a Hashable
        return list(approximations(cast(Hashable, get_embedder(source)), tuple(where)))
    except OutOfVocabularyError as exc:
        raise crud.InvalidInput(where[exc.phrase], str(exc)) from None


@lru_cache(maxsize=1024)
def approximations(embedder: NameEmbedder, names: tuple[str, ...]) -> tuple[Approximation, ...]:
    """The embedder's approximations among `names`. Cached: an embedder gives a name the same
    vector every time (it remembers each), and a robot sends the same names again and again."""
    return tuple(embedder.embed(list(names))[1].values())


@dataclass
class Prepared:
    """A checked request, ready for the model: everything that needs the database is done."""

    study: StudyRef
    version: model_registry.VersionRef
    method: Method
    examples: UserExamples
    target: Target
    approximated: list[Approximation]
    renamed: Renamed | None = None  # an inline target answered as a trained scene: its object id -> (inline id, name)


def prepare(
    session: Session,
    loaded: model_registry.LoadedModels,
    body: PredictIn,
    versions: dict[tuple[int, str | None], model_registry.VersionRef] | None = None,
) -> Prepared:
    """Everything a request needs from the database; `versions` caches version lookups (per batch).
    The target's observed objects join the examples as the user's arrangement of the target scene."""
    study = study_ref(session, body.study, loaded.studies)
    versions = {} if versions is None else versions
    version = versions.get((study.id, body.method))
    if version is None:
        version = versions[study.id, body.method] = model_registry.resolve_ref(session, study.id, study.name, body.method)
    examples = request_examples(session, study, body, loaded.scenes)
    target, observed = target_of(session, study, body.target, loaded.scenes)
    method = loaded.get(version)
    approximated = approximated_names(target, examples, body, embedding_source(method))
    renamed = None
    if body.target.objects is not None:  # an inline table that is a scene of the training: as that scene
        candidates = trained_scenes(session, study, version, method, loaded.scenes)
        match = stored_match(target, observed, candidates, cache=candidates is getattr(method, "scenes", None))
        if match is not None:
            target, observed, renamed = match
    if observed:
        examples.arrangements[target.scene.id] = observed
    if body.k is not None:
        try:
            method = method.with_options(k=body.k)
        except ValueError as exc:
            raise crud.InvalidInput(("body", "k"), str(exc)) from None
    return Prepared(study, version, method, examples, target, approximated, renamed)


def answer(prepared: Prepared, poses: dict[str, Pose]) -> PredictOut:
    """Every pose kept on the target's surface (`kept_on_surface`); an inline target answered as
    a trained scene keeps the ids and names it was asked with."""
    surface = prepared.target.scene.surface
    renamed = prepared.renamed or {}
    answered = []
    for o in prepared.target.objects():
        pose = poses[o.id]
        x, y, yaw = kept_on_surface(o.size, pose.x, pose.y, pose.yaw, surface)
        object_id, name = renamed.get(o.id, (o.id, o.name))
        answered.append({"object": object_id, "name": name, "x": x, "y": y, "yaw": yaw})
    # One validation of plain data (pydantic-core builds the nested models): cheaper than
    # constructing a PosedObject per object in Python.
    return PredictOut.model_validate(
        {
            "study": prepared.study.name,
            "method": prepared.version.method,
            "model_version": prepared.version.version,
            "poses": answered,
            "approximated": [
                {"name": a.name, "unknown": a.unknown, "used": a.used, "fallback": a.fallback} for a in prepared.approximated
            ],
        }
    )


def as_refusal(prepared: Prepared, error: Exception) -> Exception:
    """The method's refusals as 422s naming what was wrong; anything else as it is."""

    if isinstance(error, OutOfVocabularyError):
        return crud.InvalidInput(("body", "target"), str(error))
    if isinstance(error, NotApplicable):
        return crud.InvalidInput(("body",), f"{prepared.version.method} cannot answer this request: {error}")
    return error


# --- the service: one thread, batches of whatever requests are waiting ------------------------


@dataclass
class _Job:
    secret: str
    body: PredictIn
    future: asyncio.Future[PredictOut]
    prepared: Prepared | None = None
    result: PredictOut | None = None
    error: BaseException | None = None


def _drain(jobs: queue.SimpleQueue[_Job]) -> list[_Job]:
    """The next job (waiting for one) and whatever else is queued, up to MAX_BATCH. When the queue
    is empty the thread yields the GIL once (time.sleep(0)) and looks again, as long as that found
    more: requests that arrived together are still being parsed on the event loop, which waits for
    the GIL, and each batch costs NeatNet a fixed ~3 ms of tensor operations. A lone request waits
    for one yield (microseconds when nothing else runs)."""
    batch = [jobs.get()]
    while len(batch) < MAX_BATCH:
        try:
            batch.append(jobs.get_nowait())
            continue
        except queue.Empty:
            pass
        before = len(batch)
        time.sleep(0)
        while len(batch) < MAX_BATCH:
            try:
                batch.append(jobs.get_nowait())
            except queue.Empty:
                break
        if len(batch) == before:
            break
    return batch


def _deliver(jobs: list[_Job]) -> None:
    """Hand results back to the waiting coroutines: one wake-up per event loop."""
    by_loop: dict[asyncio.AbstractEventLoop, list[_Job]] = {}
    for job in jobs:
        by_loop.setdefault(job.future.get_loop(), []).append(job)
    for loop, waiting in by_loop.items():
        loop.call_soon_threadsafe(_settle, waiting)


def _settle(jobs: list[_Job]) -> None:
    for job in jobs:
        if job.future.done():  # e.g. the client went away
            continue
        if job.error is not None:
            job.future.set_exception(job.error)
        elif job.result is not None:
            job.future.set_result(job.result)
        else:  # (_compute gives every prepared job a result or an error)
            job.future.set_exception(RuntimeError("the request was neither answered nor refused"))


class PredictionService:
    """`POST /predict` behind the event loop (see the module docstring); one per app."""

    def __init__(self, sessions: Any, loaded: model_registry.LoadedModels) -> None:
        self.sessions, self.loaded = sessions, loaded
        self._jobs: queue.SimpleQueue[_Job] = queue.SimpleQueue()
        self._started = False
        self._lock = threading.Lock()

    async def predict(self, secret: str, body: PredictIn) -> PredictOut:
        """The answer for a researcher key's request; raises what the route should answer with."""
        if not self._started:
            self._start()
        job = _Job(secret, body, asyncio.get_running_loop().create_future())
        self._jobs.put(job)
        return await job.future

    def _start(self) -> None:
        with self._lock:
            if not self._started:
                threading.Thread(target=self._run, name="predict", daemon=True).start()
                self._started = True

    def _run(self) -> None:
        while True:
            batch = _drain(self._jobs)
            try:
                self._prepare_all(batch)
                by_method: dict[tuple[int, int | None], list[tuple[_Job, Prepared]]] = {}
                for job in batch:
                    if job.prepared is not None:
                        by_method.setdefault((job.prepared.version.id, job.body.k), []).append((job, job.prepared))
                for jobs in by_method.values():
                    _compute(jobs)
            except Exception as error:  # never the thread's end: later requests would wait for ever
                for job in batch:
                    if job.result is None and job.error is None:
                        job.error = error
            _deliver(batch)

    def _prepare_all(self, batch: list[_Job]) -> None:
        """The database part of every job in one session; a job's own error stays with that job."""
        try:
            with self.sessions() as session:
                keys: dict[str, crud.Researcher | None] = {}
                versions: dict = {}
                for job in batch:
                    try:
                        if job.secret not in keys:
                            keys[job.secret] = crud.researcher_for_key(session, job.secret)
                        key = keys[job.secret]
                        if key is None:
                            raise crud.Unauthorised("the researcher key is unknown or revoked")
                        if not key.may(job.body.study):  # a study-scoped key: other studies do not exist
                            raise crud.NotFound(f"no study named {job.body.study!r}")
                        job.prepared = prepare(session, self.loaded, job.body, versions)
                    except Exception as error:  # answered to that request
                        job.error = error
        except Exception as error:  # e.g. the database went away: every request fails alike
            for job in batch:
                job.prepared, job.error = None, job.error or error


def _compute(jobs: list[tuple[_Job, Prepared]]) -> None:
    """One `predict_many` for the (prepared) jobs of one method; if it fails, each job on its own,
    so the error goes to the request that caused it."""
    prepared = jobs[0][1]
    try:
        results = prepared.method.predict_many([(p.examples, p.target) for _, p in jobs])
    except Exception as error:  # handed to the waiting request(s)
        if len(jobs) > 1:
            for pair in jobs:
                _compute([pair])
        else:
            jobs[0][0].error = as_refusal(prepared, error)
        return
    for (job, p), poses in zip(jobs, results):
        try:
            job.result = answer(p, poses)
        except Exception as error:  # this request's answer alone
            job.error = as_refusal(p, error)
