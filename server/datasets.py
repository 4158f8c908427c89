"""Export a study as a dataset (sim_scenes.dataset format) and import one back. The REST API and
the CLI both use these functions, so their output is identical byte for byte."""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from collections import Counter
from collections.abc import Sequence
from datetime import timedelta
from typing import Any, cast

from pydantic import ValidationError
from sqlalchemy import CursorResult, Update, delete, insert, select, update
from sqlalchemy.orm import Session, selectinload

from model.data import own_scenes
from server import crud
from server import models as m
from server.db import writing
from server.schemas import ImportOut, StudyIn
from sim_scenes.dataset import Arrangement, ConsentVersion, Dataset, Participant, Placement, StudyInfo
from sim_scenes.schema import Scene

log = logging.getLogger(__name__)

CSV_COLUMNS = [
    "study",
    "participant_id",
    "external_id",
    "simulated",
    "participant_state",
    "scene",
    "scene_version",
    "arrangement_state",
    "revision",
    "object",
    "x",
    "y",
    "z",
    "yaw",
    "placed",
    "prolific_study_id",
    "prolific_session_id",
    "test_run",
    "consent_version",
]


def export_study(
    session: Session,
    study_name: str,
    include_drafts: bool = True,
    *,
    participants: Sequence[str] | None = None,
    state: str | None = None,
    include_tests: bool = False,
) -> Dataset:
    """The study's dataset: every participant in enrolment order, or only those of `participants`
    (public ids; an id not in the study is an InvalidInput naming it) and of `state`. Researchers'
    test runs only with `include_tests` (one named in `participants` without it: InvalidInput)."""
    study = crud.get_study(session, study_name)
    where = [m.ParticipantRow.study_id == study.id]
    if participants is not None:
        wanted = set(participants)
        found = dict(
            session.execute(
                select(m.ParticipantRow.public_id, m.ParticipantRow.test_run).where(
                    *where, m.ParticipantRow.public_id.in_(wanted)
                )
            ).all()
        )
        _refuse(sorted(wanted - set(found)), "no participant {} in study " + repr(study.name))
        if not include_tests:
            _refuse(
                sorted(pid for pid, test in found.items() if test),
                "{}: a test run; ask for test runs (include_tests) to export it",
            )
        where.append(m.ParticipantRow.public_id.in_(wanted))
    if not include_tests:
        where.append(m.ParticipantRow.test_run.is_(False))
    if state is not None:
        where.append(m.ParticipantRow.state == state)
    rows = session.scalars(
        select(m.ParticipantRow)
        .where(*where)
        .order_by(m.ParticipantRow.id)
        .options(selectinload(m.ParticipantRow.arrangements).selectinload(m.ArrangementRow.placements))
    ).all()
    scene_order = {link.scene_pk: link.position for link in study.scene_links}
    return Dataset(
        study=StudyInfo(
            name=study.name,
            title=study.title,
            scenes=[s.scene_id for s in study.scenes],
            consent_versions=_consent_versions(study),
            ask_for_computer=study.ask_for_computer,
        ),
        scenes=[crud.scene_of(s) for s in study.scenes],
        participants=[_participant(p, scene_order, include_drafts) for p in rows],
    )


def _refuse(ids: list[str], message: str) -> None:
    if ids:
        shown = ", ".join(ids[:5]) + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")
        raise crud.InvalidInput(("participants",), message.format(shown))


def _consent_versions(study: m.Study) -> list[ConsentVersion]:
    return [ConsentVersion(version=c.version, text=c.text, created_at=c.created_at) for c in study.consent_versions]


def _participant(p: m.ParticipantRow, scene_order: dict[int, int], include_drafts: bool) -> Participant:
    arrangements = sorted(p.arrangements, key=lambda a: scene_order.get(a.scene_pk, 1 << 30))
    return Participant(
        id=p.public_id,
        external_id=p.external_id,
        prolific_study_id=p.prolific_study_id,
        prolific_session_id=p.prolific_session_id,
        state=p.state,
        simulated=p.simulated,
        started_at=p.started_at,
        finished_at=p.finished_at,
        test_run=p.test_run,
        consent_version=p.consent_version,
        arrangements=[
            Arrangement(
                scene=a.scene.scene_id,
                scene_version=a.scene.version,
                state=a.state,
                revision=a.revision,
                updated_at=a.updated_at,
                placements=[
                    Placement(object=pl.object_id, x=pl.x, y=pl.y, z=pl.z, yaw=pl.yaw, placed=pl.placed) for pl in a.placements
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
                writer.writerow(
                    [
                        dataset.study.name,
                        p.id,
                        p.external_id or "",
                        int(p.simulated),
                        p.state,
                        a.scene,
                        a.scene_version,
                        a.state,
                        a.revision,
                        pl.object,
                        repr(pl.x),
                        repr(pl.y),
                        repr(pl.z),
                        repr(pl.yaw),
                        int(pl.placed),
                        p.prolific_study_id or "",
                        p.prolific_session_id or "",
                        int(p.test_run),
                        p.consent_version or "",
                    ]
                )
    return out.getvalue()


IMPORT_BATCH = 25  # participants per write transaction of a staged import
# On SQLite a writer of another process (the study server's saves) waits for the file lock by
# polling, sleeping up to 25 ms between tries in its first 128 ms (SQLite's busy handler): with
# batches back to back it kept missing the moments the lock was free. After each batch the
# import leaves the lock free this long, or as long as the batch held it if that was longer.
SQLITE_WRITER_TURN_S = 0.025
# A staged import stamps its study's created_at with every batch; one without progress for this
# long was interrupted (its process died) and is removed (`discard_interrupted_imports`).
STALE_IMPORT = timedelta(minutes=2)

# The Tables of the metadata: declarative types `__table__` as a FromClause, which insert() does not take.
_studies = m.Base.metadata.tables[m.Study.__tablename__]
_participants = m.Base.metadata.tables[m.ParticipantRow.__tablename__]
_arrangements = m.Base.metadata.tables[m.ArrangementRow.__tablename__]
_placements = m.Base.metadata.tables[m.PlacementRow.__tablename__]
_scene_definitions = m.Base.metadata.tables[m.SceneDefinition.__tablename__]


def _dml(session: Session, statement: Update) -> CursorResult[Any]:
    """`session.execute(statement)`, typed as what it returns: SQLAlchemy documents a
    CursorResult (with its rowcount) for every INSERT, UPDATE and DELETE, but types Result."""
    return cast(CursorResult[Any], session.execute(statement))


def import_dataset(session: Session, dataset: Dataset, study_name: str | None = None) -> ImportOut:
    """Load a dataset into a new study (named as in the file unless `study_name` is given), in the
    caller's transaction. The scenes come from the file, so datasets made by other tools need no
    catalogue entry. Participant ids are kept, so export(import(d)) == d."""
    study, out = _stage(session, dataset, _checked(session, dataset, study_name))
    _store_participants(session, study, dataset.participants)
    return out


def import_in_batches(session: Session, dataset: Dataset, study_name: str | None, actor: str) -> ImportOut:
    """`import_dataset` as a researcher job (REST and CLI): in short write transactions of
    IMPORT_BATCH participants, so participants' saves never wait long for the database (on SQLite
    a write transaction holds its one writer lock). The study stays `crud.IMPORTING`, seen by no
    read path, until one UPDATE makes it visible; on any failure its rows are deleted again (or,
    if even that fails, once stale). The session must have no write transaction open."""
    discard_interrupted_imports(session)
    info = _checked(session, dataset, study_name)  # before any write transaction: it takes a while
    with writing(session):
        study, out = _stage(session, dataset, info, status=crud.IMPORTING)
    try:
        sqlite = session.get_bind().dialect.name == "sqlite"
        for start in range(0, len(dataset.participants), IMPORT_BATCH):
            began = time.perf_counter()
            with writing(session):
                _stamp_progress(session, study.id)
                _store_participants(session, study, dataset.participants[start : start + IMPORT_BATCH])
            if sqlite:  # a turn for waiting writers (see SQLITE_WRITER_TURN_S)
                time.sleep(max(SQLITE_WRITER_TURN_S, time.perf_counter() - began))
        with writing(session):
            _reveal(session, study.id)
            crud.audit(session, actor, "import", f"{out.study}: {out.participants} participants")
    except BaseException:
        session.rollback()
        try:
            with writing(session):
                _discard(session, study.id)
        except Exception:  # e.g. the database is down: the original error matters more
            log.warning("the staged import of %r is removed once stale (%s)", out.study, STALE_IMPORT, exc_info=True)
        raise
    return out


def discard_interrupted_imports(session: Session) -> int:
    """Delete the staged rows of imports that stopped making progress (their process died); at
    start-up (`tidysim serve`) and before every import. Returns how many were removed."""
    cutoff = m.utcnow() - STALE_IMPORT
    with writing(session):
        stale = session.scalars(select(m.Study.id).where(m.Study.status == crud.IMPORTING, m.Study.created_at < cutoff)).all()
        for study_id in stale:
            _discard(session, study_id)
    return len(stale)


def _checked(session: Session, dataset: Dataset, study_name: str | None) -> StudyIn:
    """Every record checked (nothing is written before): the new study's definition."""
    name = study_name or dataset.study.name
    check_records(dataset)
    try:
        info = StudyIn(
            name=name, title=dataset.study.title, scenes=dataset.study.scenes, ask_for_computer=dataset.study.ask_for_computer
        )
    except ValidationError as exc:  # e.g. an empty scene list or an over-long title: 422, not 500
        error = exc.errors()[0]
        raise crud.InvalidInput(("body", "study", *error["loc"]), error["msg"]) from None
    ids = [p.id for p in dataset.participants]
    taken = session.scalar(select(m.ParticipantRow.public_id).where(m.ParticipantRow.public_id.in_(ids)).limit(1))
    if taken is not None:  # (an import at the same time meets the unique constraint: a 409 too)
        raise crud.Conflict(f"participant id {taken!r} is taken: give the file's participants ids of their own")
    return info


def _stage(session: Session, dataset: Dataset, info: StudyIn, status: str = "open") -> tuple[m.Study, ImportOut]:
    """Create the checked study and its scenes."""
    scenes = {s.id: s for s in dataset.scenes}
    study = crud.create_study(session, info, scenes=[scenes[sid] for sid in dataset.study.scenes])
    study.status = status
    if dataset.study.consent_versions:  # the file's consent texts replace the new study's empty one
        study.consent_versions.clear()
        session.flush()
        study.consent_versions.extend(
            m.ConsentVersionRow(version=c.version, text=c.text, created_at=c.created_at or m.utcnow())
            for c in sorted(dataset.study.consent_versions, key=lambda c: c.version)
        )
        study.consent_text = study.consent_versions[-1].text
    session.flush()
    arrangements = sum(len({a.scene for a in p.arrangements}) for p in dataset.participants)
    return study, ImportOut(
        study=info.name, participants=len(dataset.participants), arrangements=arrangements, notes=_version_notes(study, scenes)
    )


def _store_participants(session: Session, study: m.Study, participants: list[Participant]) -> None:
    """Three multi-row INSERTs (participants, arrangements, placements), ids returned in order."""
    if not participants:
        return
    conn, now = session.connection(), m.utcnow()
    participant_ids = (
        conn.execute(
            insert(_participants).returning(_participants.c.id, sort_by_parameter_order=True),
            [
                {
                    "public_id": p.id,
                    "study_id": study.id,
                    "external_id": p.external_id,
                    "state": p.state,
                    "simulated": p.simulated,
                    "prolific_study_id": p.prolific_study_id,
                    "prolific_session_id": p.prolific_session_id,
                    "started_at": p.started_at or now,
                    "finished_at": p.finished_at,
                    "test_run": p.test_run,
                    "consent_version": p.consent_version,
                }
                for p in participants
            ],
        )
        .scalars()
        .all()
    )
    scene_rows = [(link.scene.scene_id, link.scene.id) for link in study.scene_links]
    rows, given = [], []
    for participant_id, p in zip(participant_ids, participants, strict=True):
        by_scene = {a.scene: a for a in p.arrangements}
        for scene_id, scene_pk in scene_rows:
            a = by_scene.get(scene_id)
            given.append(a)
            rows.append(
                {
                    "participant_id": participant_id,
                    "scene_pk": scene_pk,
                    "state": a.state if a else "draft",
                    "revision": a.revision if a else 0,
                    "seq": a.revision if a else 0,
                    "updated_at": (a.updated_at if a else None) or now,
                }
            )
    arrangement_ids = (
        conn.execute(insert(_arrangements).returning(_arrangements.c.id, sort_by_parameter_order=True), rows).scalars().all()
    )
    placements = [
        {
            "arrangement_id": arrangement_id,
            "object_id": pl.object,
            "x": pl.x,
            "y": pl.y,
            "z": pl.z,
            "yaw": pl.yaw,
            "placed": pl.placed,
        }
        for arrangement_id, a in zip(arrangement_ids, given, strict=True)
        if a
        for pl in a.placements
    ]
    if placements:
        conn.execute(insert(_placements), placements)


def _stamp_progress(session: Session, study_id: int) -> None:
    done = _dml(
        session,
        update(_studies).where(_studies.c.id == study_id, _studies.c.status == crud.IMPORTING).values(created_at=m.utcnow()),
    )
    if done.rowcount != 1:
        raise crud.Conflict("the import was interrupted and its rows removed; import the file again")


def _reveal(session: Session, study_id: int) -> None:
    """One statement makes the whole study visible (its created_at: the moment it was)."""
    done = _dml(
        session,
        update(_studies)
        .where(_studies.c.id == study_id, _studies.c.status == crud.IMPORTING)
        .values(status="open", created_at=m.utcnow()),
    )
    if done.rowcount != 1:
        raise crud.Conflict("the import was interrupted and its rows removed; import the file again")


def _discard(session: Session, study_id: int) -> None:
    """Delete a staged study (the database cascades to its participants, arrangements and
    placements) and the scene versions it alone had stored."""
    scene_pks = session.scalars(select(m.StudyScene.scene_pk).where(m.StudyScene.study_id == study_id)).all()
    session.execute(delete(_studies).where(_studies.c.id == study_id, _studies.c.status == crud.IMPORTING))
    used = select(m.StudyScene.scene_pk).union(select(m.ArrangementRow.scene_pk), select(m.RatingItem.scene_pk))
    session.execute(
        delete(_scene_definitions).where(
            m.SceneDefinition.id.in_(scene_pks), m.SceneDefinition.catalogued_at.is_(None), m.SceneDefinition.id.not_in(used)
        )
    )
    session.expire_all()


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
                raise crud.InvalidInput(
                    (*where, "arrangements", j, "scene"),
                    f"participant {p.id!r}: scene {a.scene!r} is not one of the study's scenes",
                )
            try:
                crud.validate_placements(scenes[a.scene], a.placements, require_all=a.state == "submitted")
            except crud.InvalidInput as exc:
                raise crud.InvalidInput(
                    (*where, "arrangements", j, *exc.loc[1:]), f"participant {p.id!r}, scene {a.scene!r}: {exc.msg}"
                ) from None
        unsubmitted = set(dataset.study.scenes) - {a.scene for a in p.arrangements if a.state == "submitted"}
        if p.state == "finished" and unsubmitted:
            missing = sorted(unsubmitted)
            named = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
            message = f"participant {p.id!r} is finished but has not submitted {named}"
            submitted = Counter(a.scene for q in dataset.participants for a in q.arrangements if a.state == "submitted")
            if own_scenes(submitted):  # every participant would be missing the others' scenes
                message += (
                    f"; each participant arranged a scene of their own ({len(submitted)} scenes), and a study's "
                    "participants all arrange its scenes, so train and evaluate from the file itself: "
                    "tidysim train --data FILE, tidysim evaluate --data FILE"
                )
            raise crud.InvalidInput((*where, "state"), message)


def _version_notes(study: m.Study, given: dict[str, Scene]) -> list[str]:
    """Scenes stored under another version than the file's (see crud.store_scene)."""
    return [
        f"scene {row.scene_id!r}: the file's v{given[row.scene_id].version} is stored as v{row.version} "
        f"(the database assigns versions, and its v{given[row.scene_id].version} of this id is a different scene)"
        for row in study.scenes
        if row.version != given[row.scene_id].version
    ]
