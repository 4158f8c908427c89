"""Export a study as a dataset (sim_scenes.dataset format) and import one back. The REST API and
the CLI both use these functions, so their output is identical byte for byte."""

from __future__ import annotations

import csv
import io
import json

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from server import crud
from server import models as m
from server.schemas import ImportOut, StudyIn
from sim_scenes.dataset import Arrangement, Dataset, Participant, Placement, StudyInfo
from sim_scenes.schema import Scene

CSV_COLUMNS = [
    "study", "participant_id", "external_id", "simulated", "participant_state", "scene", "scene_version",
    "arrangement_state", "revision", "object", "x", "y", "z", "yaw", "placed", "prolific_study_id",
    "prolific_session_id",
]  # fmt: skip


def export_study(session: Session, study_name: str, include_drafts: bool = True) -> Dataset:
    study = crud.get_study(session, study_name)
    participants = session.scalars(
        select(m.Participant)
        .where(m.Participant.study_id == study.id)
        .order_by(m.Participant.id)
        .options(selectinload(m.Participant.arrangements).selectinload(m.Arrangement.placements))
    ).all()
    scene_order = {link.scene_pk: link.position for link in study.scene_links}
    return Dataset(
        study=StudyInfo(name=study.name, title=study.title, scenes=[s.scene_id for s in study.scenes]),
        scenes=[crud.scene_of(s) for s in study.scenes],
        participants=[_participant(p, scene_order, include_drafts) for p in participants],
    )


def _participant(p: m.Participant, scene_order: dict[int, int], include_drafts: bool) -> Participant:
    arrangements = sorted(p.arrangements, key=lambda a: scene_order.get(a.scene_pk, 1 << 30))
    return Participant(
        id=p.public_id,
        external_id=p.external_id,
        prolific_study_id=p.prolific_study_id,
        prolific_session_id=p.prolific_session_id,
        state=p.state,  # type: ignore[arg-type]
        simulated=p.simulated,
        started_at=p.started_at,
        finished_at=p.finished_at,
        arrangements=[
            Arrangement(
                scene=a.scene.scene_id,
                scene_version=a.scene.version,
                state=a.state,  # type: ignore[arg-type]
                revision=a.revision,
                updated_at=a.updated_at,
                placements=[
                    Placement(object=pl.object_id, x=pl.x, y=pl.y, z=pl.z, yaw=pl.yaw, placed=pl.placed)
                    for pl in a.placements
                ],
            )
            for a in arrangements
            if (a.revision > 0 or a.placements) and (include_drafts or a.state == "submitted")
        ],
    )


def dump_json(dataset: Dataset) -> str:
    return json.dumps(dataset.model_dump(mode="json"), indent=1, sort_keys=True) + "\n"


def to_csv(dataset: Dataset) -> str:
    """One row per placement."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for p in dataset.participants:
        for a in p.arrangements:
            for pl in a.placements:
                writer.writerow([
                    dataset.study.name, p.id, p.external_id or "", int(p.simulated), p.state, a.scene,
                    a.scene_version, a.state, a.revision, pl.object, repr(pl.x), repr(pl.y), repr(pl.z),
                    repr(pl.yaw), int(pl.placed), p.prolific_study_id or "", p.prolific_session_id or "",
                ])  # fmt: skip
    return out.getvalue()


def import_dataset(session: Session, dataset: Dataset, study_name: str | None = None) -> ImportOut:
    """Load a dataset into a new study (named as in the file unless `study_name` is given). The
    scenes come from the file, so datasets made by other tools need no catalogue entry. Participant
    ids are kept, so export(import(d)) == d."""
    name = study_name or dataset.study.name
    scenes = {s.id: s for s in dataset.scenes}
    check_records(dataset)
    try:
        info = StudyIn(name=name, title=dataset.study.title, scenes=dataset.study.scenes)
    except ValidationError as exc:  # e.g. an empty scene list or an over-long title: 422, not 500
        error = exc.errors()[0]
        raise crud.InvalidInput(("body", "study", *error["loc"]), error["msg"]) from None
    study = crud.create_study(session, info, scenes=[scenes[sid] for sid in dataset.study.scenes])
    scene_rows = {link.scene.scene_id: link.scene for link in study.scene_links}
    arrangements = 0
    for p in dataset.participants:
        if session.scalar(select(m.Participant.id).where(m.Participant.public_id == p.id)) is not None:
            raise crud.Conflict(f"participant id {p.id!r} already exists in another study")
        row = m.Participant(
            public_id=p.id, study_id=study.id, external_id=p.external_id, state=p.state, simulated=p.simulated,
            prolific_study_id=p.prolific_study_id, prolific_session_id=p.prolific_session_id,
            finished_at=p.finished_at, **({"started_at": p.started_at} if p.started_at else {}),
        )  # fmt: skip
        session.add(row)
        session.flush()
        given = {a.scene: a for a in p.arrangements}
        for scene_id, scene_row in scene_rows.items():
            a = given.get(scene_id)
            session.add(
                m.Arrangement(
                    participant_id=row.id,
                    scene_pk=scene_row.id,
                    state=a.state if a else "draft",
                    revision=a.revision if a else 0,
                    seq=a.revision if a else 0,
                    **({"updated_at": a.updated_at} if a and a.updated_at else {}),
                    placements=[
                        m.Placement(object_id=pl.object, **pl.model_dump(exclude={"object"})) for pl in a.placements
                    ]
                    if a
                    else [],
                )
            )
            arrangements += a is not None
    session.flush()
    return ImportOut(study=name, participants=len(dataset.participants), arrangements=arrangements,
                     notes=_version_notes(study, scenes))  # fmt: skip


def check_records(dataset: Dataset) -> None:
    """The participant API's rules for every record, so an import stores nothing a participant
    could not have (the field bounds are the shared Placement / Participant schema): placements
    through crud.validate_placements (known objects once each, placed ones on the surface, a
    submitted arrangement with every object placed), arrangements of the study's scenes only,
    finished = every scene submitted. Raises InvalidInput naming the first bad record."""
    scenes = {s.id: s for s in dataset.scenes}
    for i, p in enumerate(dataset.participants):
        where = ("body", "participants", i)
        for j, a in enumerate(p.arrangements):
            if a.scene not in dataset.study.scenes:
                raise crud.InvalidInput((*where, "arrangements", j, "scene"),
                                        f"participant {p.id!r}: scene {a.scene!r} is not one of the study's scenes")  # fmt: skip
            try:
                crud.validate_placements(scenes[a.scene], a.placements, require_all=a.state == "submitted")
            except crud.InvalidInput as exc:
                raise crud.InvalidInput((*where, "arrangements", j, *exc.loc[1:]),
                                        f"participant {p.id!r}, scene {a.scene!r}: {exc.msg}") from None  # fmt: skip
        unsubmitted = set(dataset.study.scenes) - {a.scene for a in p.arrangements if a.state == "submitted"}
        if p.state == "finished" and unsubmitted:
            raise crud.InvalidInput((*where, "state"),
                                    f"participant {p.id!r} is finished but has not submitted {', '.join(sorted(unsubmitted))}")  # fmt: skip


def _version_notes(study: m.Study, given: dict[str, Scene]) -> list[str]:
    """Scenes stored under another version than the file's (see crud.store_scene)."""
    return [
        f"scene {row.scene_id!r}: the file's v{given[row.scene_id].version} is stored as v{row.version} "
        f"(the database assigns versions, and its v{given[row.scene_id].version} of this id is a different scene)"
        for row in study.scenes
        if row.version != given[row.scene_id].version
    ]
