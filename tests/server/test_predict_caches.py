"""The prediction service's study cache (server/predict.py study_ref, LoadedModels.studies): a
study's pinned scenes are read once per STUDY_CACHE_SECONDS, and read again after."""

from __future__ import annotations

import queue

from cachetools import TTLCache

from model.data import Pose
from model.methods.base import Target
from server import model_registry, predict
from server.config import Settings
from server.db import session_scope
from server.predict import inline_scene, stored_match, study_ref
from server.schemas import ObjectIn
from sim_scenes.catalog import get_scene


class Clock:
    """A timer the test moves by hand: the cache's expiry without waiting."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_changed_scene_list_is_read_once_the_cached_study_expires(client, admin: dict, study: str, settings: Settings) -> None:
    clock = Clock()
    cache: TTLCache = TTLCache(maxsize=8, ttl=model_registry.STUDY_CACHE_SECONDS, timer=clock)
    with session_scope(settings) as session:
        assert set(study_ref(session, study, cache).pinned) == {"abstract_1", "dining"}
    changed = client.patch(f"/api/studies/{study}", json={"scenes": ["dining"]}, headers=admin)
    assert changed.status_code == 200, changed.text
    with session_scope(settings) as session:
        clock.now = model_registry.STUDY_CACHE_SECONDS / 2
        assert set(study_ref(session, study, cache).pinned) == {"abstract_1", "dining"}  # still the cached one
        clock.now = model_registry.STUDY_CACHE_SECONDS + 0.01
        assert set(study_ref(session, study, cache).pinned) == {"dining"}
        assert set(study_ref(session, study).pinned) == {"dining"}  # without a cache: always read


def test_the_loaded_models_keep_a_bounded_study_cache() -> None:
    studies = model_registry.LoadedModels().studies
    assert isinstance(studies, TTLCache)
    assert studies.maxsize == model_registry.STUDY_CACHE_SIZE and studies.ttl == model_registry.STUDY_CACHE_SECONDS


def test_a_batch_takes_what_the_event_loop_queues_while_the_service_yields(monkeypatch) -> None:
    """_drain yields the GIL when the queue is empty and looks again as long as a yield found more:
    here the first two yields let two more requests in, the third finds none and ends the batch."""

    jobs: queue.SimpleQueue = queue.SimpleQueue()
    for name in ("a", "b"):
        jobs.put(name)
    arriving = ["c", "d"]
    yields = []

    def sleep(seconds: float) -> None:  # stands for the event loop running while the service thread waits
        yields.append(seconds)
        if arriving:
            jobs.put(arriving.pop(0))

    monkeypatch.setattr(predict.time, "sleep", sleep)
    assert predict._drain(jobs) == ["a", "b", "c", "d"]
    assert yields == [0, 0, 0]
    jobs.put("e")
    monkeypatch.setattr(predict, "MAX_BATCH", 1)
    assert predict._drain(jobs) == ["e"] and len(yields) == 3  # a full batch does not yield


def test_an_inline_tables_match_to_a_trained_scene_is_kept_per_candidates() -> None:
    office = get_scene("office")
    objects = [ObjectIn(name=o.name.upper(), size=o.size) for o in office.objects]
    objects[0] = ObjectIn(name=objects[0].name, size=objects[0].size, x=0.1, y=0.1)
    scene, observed = inline_scene("request-target", objects, (office.surface.width, office.surface.depth), ("body",))
    target = Target(scene, [o for o in scene.object_ids if o not in observed])
    trained = {"office": office}
    first = stored_match(target, observed, trained, cache=True)
    again = stored_match(target, observed, trained, cache=True)
    assert first is not None and again is not None
    assert first[0].scene is office and again[0].object_ids == first[0].object_ids == [o.id for o in office.objects[1:]]
    assert again[1] == first[1] == {office.objects[0].id: Pose(0.1, 0.1, 0.0)}
    assert again[2][office.objects[0].id] == (scene.object_ids[0], office.objects[0].name.upper())
    assert stored_match(target, observed, {"dining": get_scene("dining")}, cache=True) is None  # other candidates: no match
