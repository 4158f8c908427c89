"""Personalised arrangements on request: a user's examples + objects to place -> a pose per object,
from the study's active model (or any fitted method by name)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import crud, model_registry
from server import models as m
from server.schemas import PosedObject, PredictIn, PredictOut, TargetIn
from sim_scenes.schema import Scene, Surface


def scene_for(session: Session, study: m.Study, scene_id: str, loc: tuple) -> Scene:
    """A scene as the study pinned it, else from the catalogue."""
    for row in study.scenes:
        if row.scene_id == scene_id:
            return crud.scene_of(row)
    try:
        return crud.catalogue_scene(scene_id)
    except crud.NotFound as exc:
        raise crud.InvalidInput(loc, str(exc)) from None


def user_examples(session: Session, study: m.Study, body: PredictIn):  # noqa: ANN201 - model.methods.UserExamples
    from model.methods.base import Pose, UserExamples

    if body.participant_id is not None and body.examples is not None:
        raise crud.InvalidInput(("body", "examples"), "give either participant_id or examples, not both")
    if body.participant_id is not None:
        participant = crud.get_participant(session, study, body.participant_id)
        arrangements = {}
        for a in participant.arrangements:
            if a.state == "submitted":
                placements = session.scalars(select(m.Placement).where(m.Placement.arrangement_id == a.id)).all()
                arrangements[a.scene.scene_id] = {p.object_id: Pose(p.x, p.y, p.yaw) for p in placements if p.placed}
        return UserExamples(participant.public_id, arrangements)
    arrangements = {}
    for i, example in enumerate(body.examples or []):
        loc = ("body", "examples", i)
        scene = scene_for(session, study, example.scene, (*loc, "scene"))
        if example.scene in arrangements:
            raise crud.InvalidInput((*loc, "scene"), f"scene {example.scene!r} appears twice in the examples")
        crud.validate_placements(scene, example.placements, require_all=False)
        arrangements[example.scene] = {p.object: Pose(p.x, p.y, p.yaw) for p in example.placements if p.placed}
    return UserExamples("request", arrangements)


def target_of(session: Session, study: m.Study, target: TargetIn):  # noqa: ANN201 - model.methods.Target
    from model.methods.base import Target, target_from_names

    if (target.scene is None) == (target.objects is None):
        raise crud.InvalidInput(("body", "target"), "give exactly one of target.scene or target.objects")
    if target.scene is not None:
        scene = scene_for(session, study, target.scene, ("body", "target", "scene"))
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


def predict(session: Session, loaded: model_registry.LoadedModels, body: PredictIn) -> PredictOut:
    from model.embeddings import OutOfVocabularyError
    from model.methods.base import NotApplicable

    study = crud.get_study(session, body.study)
    version = model_registry.resolve(session, study, body.method)
    examples = user_examples(session, study, body)
    target = target_of(session, study, body.target)
    method = loaded.get(version)
    try:
        poses = method.predict(examples, target)
    except OutOfVocabularyError as exc:
        raise crud.InvalidInput(("body", "target"), f"not in the word-embedding vocabulary: {exc}") from None
    except NotApplicable as exc:
        raise crud.InvalidInput(("body",), f"{version.method} cannot answer this request: {exc}") from None
    return PredictOut(
        study=study.name,
        method=version.method,
        model_version=version.version,
        poses=[
            PosedObject(object=o.id, name=o.name, x=poses[o.id].x, y=poses[o.id].y, yaw=poses[o.id].yaw)
            for o in target.objects()
        ],
    )
