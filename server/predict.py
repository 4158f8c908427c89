"""Personalised arrangements on request: a user's examples + objects to place -> a pose per object,
from the study's active model (or any fitted method by name).

The hot path (measured in benchmarks/bench_predict.py) keeps per-request work small:
- the study is read as (id, name) and its pinned scenes as (pk, scene id), cached for 2 s; scene
  definitions are immutable per pk, so they are parsed once and cached;
- the active version is read on every request with one Core query (a swap takes effect at once),
  the loaded method is cached by version (model_registry.LoadedModels);
- concurrent requests for the same version are batched: one thread per loaded method runs
  `predict_many` on whatever requests are waiting (opportunistic: no waiting for a batch to fill,
  so a lone request is not delayed), which turns 20 small forward passes into one.
"""

from __future__ import annotations

import asyncio
import queue
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import crud, model_registry
from server import models as m
from server.schemas import PosedObject, PredictIn, PredictOut, TargetIn
from sim_scenes.schema import Scene, Surface

MAX_BATCH = 64


@dataclass(frozen=True)
class StudyRef:
    """What prediction needs of a study: no relationships loaded."""

    id: int
    name: str
    pinned: dict[str, int]  # scene id -> scene definition pk


STUDY_CACHE_SECONDS = 2.0  # a study's scene list can change (PATCH, before anyone enrols): re-read soon


def study_ref(session: Session, name: str, cache: dict[str, tuple[float, StudyRef]] | None = None) -> StudyRef:
    """The study's id and pinned scenes, cached for a moment (the active model is not cached)."""
    now = time.monotonic()
    cached = cache.get(name) if cache is not None else None
    if cached is not None and cached[0] > now:
        return cached[1]
    ref = _read_study_ref(session, name)
    if cache is not None:
        cache[name] = (now + STUDY_CACHE_SECONDS, ref)
    return ref


def _read_study_ref(session: Session, name: str) -> StudyRef:
    row = session.execute(select(m.Study.id, m.Study.name).where(m.Study.name == name)).first()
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


def scene_for(session: Session, study: StudyRef, scene_id: str, loc: tuple, cache: dict[int, Scene] | None = None) -> Scene:
    """A scene as the study pinned it, else from the catalogue."""
    if scene_id in study.pinned:
        return pinned_scene(session, study.pinned[scene_id], {} if cache is None else cache)
    try:
        return crud.catalogue_scene(scene_id)
    except crud.NotFound as exc:
        raise crud.InvalidInput(loc, str(exc)) from None


def user_examples(session: Session, study: StudyRef, body: PredictIn, scenes: dict[int, Scene] | None = None):  # noqa: ANN201
    from model.methods.base import Pose, UserExamples

    if body.participant_id is not None and body.examples is not None:
        raise crud.InvalidInput(("body", "examples"), "give either participant_id or examples, not both")
    if body.participant_id is not None:
        participant = crud.get_participant(session, crud.get_study(session, study.name), body.participant_id)
        arrangements = {}
        for a in participant.arrangements:
            if a.state == "submitted":
                placements = session.scalars(select(m.Placement).where(m.Placement.arrangement_id == a.id)).all()
                arrangements[a.scene.scene_id] = {p.object_id: Pose(p.x, p.y, p.yaw) for p in placements if p.placed}
        return UserExamples(participant.public_id, arrangements)
    arrangements = {}
    for i, example in enumerate(body.examples or []):
        loc = ("body", "examples", i)
        scene = scene_for(session, study, example.scene, (*loc, "scene"), scenes)
        if example.scene in arrangements:
            raise crud.InvalidInput((*loc, "scene"), f"scene {example.scene!r} appears twice in the examples")
        crud.validate_placements(scene, example.placements, require_all=False)
        arrangements[example.scene] = {p.object: Pose(p.x, p.y, p.yaw) for p in example.placements if p.placed}
    return UserExamples("request", arrangements)


def target_of(session: Session, study: StudyRef, target: TargetIn, scenes: dict[int, Scene] | None = None):  # noqa: ANN201
    from model.methods.base import Target, target_from_names

    if (target.scene is None) == (target.objects is None):
        raise crud.InvalidInput(("body", "target"), "give exactly one of target.scene or target.objects")
    if target.scene is not None:
        scene = scene_for(session, study, target.scene, ("body", "target", "scene"), scenes)
        return Target(scene, scene.object_ids)
    names = [o.name.strip().lower() for o in target.objects or []]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise crud.InvalidInput(("body", "target", "objects", i, "name"), f"object {name!r} appears twice")
    sizes = [tuple(o.size) if o.size else (0.1, 0.1, 0.1) for o in target.objects or []]
    surface = Surface(width=target.surface[0], depth=target.surface[1]) if target.surface else None
    try:
        return target_from_names(names, sizes, surface)
    except ValueError as exc:
        raise crud.InvalidInput(("body", "target", "objects"), str(exc)) from None


@dataclass
class Prepared:
    """A checked request, ready for the model: everything that needs the database is done."""

    study: StudyRef
    version: model_registry.VersionRef
    method: Any
    examples: Any
    target: Any


def prepare(session: Session, loaded: model_registry.LoadedModels, body: PredictIn) -> Prepared:
    study = study_ref(session, body.study, loaded.studies)
    version = model_registry.resolve_ref(session, study.id, study.name, body.method)
    examples = user_examples(session, study, body, loaded.scenes)
    target = target_of(session, study, body.target, loaded.scenes)
    return Prepared(study, version, loaded.get(version), examples, target)


def answer(prepared: Prepared, poses: dict) -> PredictOut:
    return PredictOut(
        study=prepared.study.name,
        method=prepared.version.method,
        model_version=prepared.version.version,
        poses=[
            PosedObject(object=o.id, name=o.name, x=poses[o.id].x, y=poses[o.id].y, yaw=poses[o.id].yaw)
            for o in prepared.target.objects()
        ],
    )


@contextmanager
def model_errors(prepared: Prepared) -> Iterator[None]:
    """The method's refusals as 422s naming what was wrong."""
    from model.embeddings import OutOfVocabularyError
    from model.methods.base import NotApplicable

    try:
        yield
    except OutOfVocabularyError as exc:
        raise crud.InvalidInput(("body", "target"), f"not in the word-embedding vocabulary: {exc}") from None
    except NotApplicable as exc:
        raise crud.InvalidInput(("body",), f"{prepared.version.method} cannot answer this request: {exc}") from None


def predict(session: Session, loaded: model_registry.LoadedModels, body: PredictIn) -> PredictOut:
    """The whole request in this thread (the REST route uses `prepare` + `predict_async`)."""
    prepared = prepare(session, loaded, body)
    session.close()  # the database is not needed while the model runs: give the connection back
    with model_errors(prepared):
        poses = batcher_for(prepared.method).predict(prepared.examples, prepared.target)
    return answer(prepared, poses)


async def predict_async(prepared: Prepared) -> PredictOut:
    """Wait for the model on the event loop: no worker thread is blocked meanwhile, and a whole
    batch is handed back with one wake-up of the loop."""
    with model_errors(prepared):
        poses = await batcher_for(prepared.method).predict_async(prepared.examples, prepared.target)
    return answer(prepared, poses)


# --- batching ---------------------------------------------------------------------------------


@dataclass
class _Job:
    examples: Any
    target: Any
    done: threading.Event | None = None  # a waiting thread, or
    future: asyncio.Future | None = None  # a waiting coroutine
    result: Any = None
    error: BaseException | None = None


class PredictionBatcher:
    """Runs one method's predictions on a thread of its own, several waiting requests at a time."""

    def __init__(self, method: Any) -> None:
        self.method = method
        self._jobs: queue.SimpleQueue[_Job] = queue.SimpleQueue()
        threading.Thread(target=self._run, name=f"predict-{getattr(method, 'name', 'method')}", daemon=True).start()

    def predict(self, examples: Any, target: Any) -> Any:
        job = _Job(examples, target, done=threading.Event())
        self._jobs.put(job)
        job.done.wait()
        if job.error is not None:
            raise job.error
        return job.result

    async def predict_async(self, examples: Any, target: Any) -> Any:
        job = _Job(examples, target, future=asyncio.get_running_loop().create_future())
        self._jobs.put(job)
        return await job.future

    def _run(self) -> None:
        while True:
            batch = [self._jobs.get()]
            while len(batch) < MAX_BATCH:
                try:
                    batch.append(self._jobs.get_nowait())
                except queue.Empty:
                    break
            self._compute(batch)
            self._deliver(batch)

    def _compute(self, batch: list[_Job]) -> None:
        try:
            results = self.method.predict_many([(j.examples, j.target) for j in batch])
        except BaseException as error:  # noqa: BLE001 - handed to the waiting request(s)
            if len(batch) > 1:  # find whose request it was: answer each on its own
                for job in batch:
                    self._compute([job])
                return
            batch[0].error = error
            return
        for job, result in zip(batch, results):
            job.result = result

    @staticmethod
    def _deliver(batch: list[_Job]) -> None:
        by_loop: dict[asyncio.AbstractEventLoop, list[_Job]] = {}
        for job in batch:
            if job.future is not None:
                by_loop.setdefault(job.future.get_loop(), []).append(job)
            elif job.done is not None:
                job.done.set()
        for loop, jobs in by_loop.items():
            loop.call_soon_threadsafe(_settle, jobs)


def _settle(jobs: list[_Job]) -> None:
    for job in jobs:
        if job.future is None or job.future.done():  # e.g. the client went away
            continue
        if job.error is not None:
            job.future.set_exception(job.error)
        else:
            job.future.set_result(job.result)


_batchers: dict[int, PredictionBatcher] = {}
_batchers_lock = threading.Lock()


def batcher_for(method: Any) -> PredictionBatcher:
    batcher = _batchers.get(id(method))
    if batcher is None or batcher.method is not method:
        with _batchers_lock:
            batcher = _batchers.get(id(method))
            if batcher is None or batcher.method is not method:
                batcher = _batchers[id(method)] = PredictionBatcher(method)
    return batcher
