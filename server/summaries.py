"""What the researcher dashboard shows of a study, read in SQL: progress counts, per-scene
submissions, time per scene and drop-out, enrolment over time, a page of the participant list,
and every participant's placements of one scene (the overlay). Read-only; aggregates are
computed by the database, never by loops over participants."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import get_args

import numpy as np
from sqlalchemy import (
    ColumnClause,
    ColumnElement,
    ColumnExpressionArgument,
    Integer,
    Subquery,
    and_,
    case,
    cast,
    exists,
    func,
    literal_column,
    or_,
    select,
)
from sqlalchemy.orm import Session
from sqlalchemy.sql.elements import SQLCoreOperations

from server import crud
from server import models as m
from server.schemas import (
    ConsentVersionOut,
    EnrolmentBucket,
    ObjectOverlay,
    ParticipantArrangements,
    ParticipantSort,
    ParticipantSummary,
    SceneOverlay,
    SceneStats,
    StudySummary,
)
from sim_scenes.dataset import Placement
from sim_scenes.truth import StudyTruth, load_study_truth, study_sidecar_path

# An object's poses (an n x 3 array of x, y, yaw) and the participant of each row.
ObjectPoses = tuple[np.ndarray, list[str]]

# Bucket widths for the enrolment plot: the narrowest that keeps it to MAX_BUCKETS points.
BUCKET_SECONDS = (60, 300, 900, 3600, 6 * 3600, 86400, 7 * 86400, 30 * 86400)
MAX_BUCKETS = 60

# Seconds computed in SQL: a float (SQLite's julianday), or PostgreSQL's EXTRACT, a numeric that
# SQLAlchemy types Integer.
Seconds = ColumnElement[float] | ColumnElement[int]


def epoch_seconds(session: Session, column: ColumnExpressionArgument[datetime | None]) -> Seconds:
    """Seconds since 1970 of a timestamp column, in SQL (SQLite keeps timestamps as UTC text)."""
    if session.get_bind().dialect.name == "sqlite":
        return (func.julianday(column) - 2440587.5) * 86400.0
    return func.extract("epoch", column)


def _whole_seconds(session: Session, column: ColumnExpressionArgument[datetime | None]) -> ColumnElement[int]:
    if session.get_bind().dialect.name == "sqlite":
        return cast(func.strftime("%s", column), Integer)
    return cast(func.floor(func.extract("epoch", column)), Integer)


def _of_study(study: m.Study, include_tests: bool = True) -> ColumnElement[bool]:
    """The study's participants; without `include_tests`, researchers' test runs left out."""
    if include_tests:
        return m.ParticipantRow.study_id == study.id
    return and_(m.ParticipantRow.study_id == study.id, m.ParticipantRow.test_run.is_(False))


# --- the study's summary -------------------------------------------------------------------


def study_summary(
    session: Session, study: m.Study, idle_minutes: int, now: datetime | None = None, include_tests: bool = False
) -> StudySummary:
    """The study's figures; researchers' test runs counted only with `include_tests`."""
    now = now or datetime.now(timezone.utc)
    of_study = _of_study(study, include_tests)
    by_state = dict(
        session.execute(select(m.ParticipantRow.state, func.count()).where(of_study).group_by(m.ParticipantRow.state)).all()
    )
    simulated = session.scalar(select(func.count()).where(of_study, m.ParticipantRow.simulated.is_(True))) or 0
    test_runs = session.scalar(select(func.count()).where(_of_study(study), m.ParticipantRow.test_run.is_(True))) or 0
    enrolled = sum(by_state.values())
    return StudySummary(
        study=study.name,
        status=study.status,
        enrolled=enrolled,
        consented=enrolled,
        finished=by_state.get("finished", 0),
        by_state=by_state,
        simulated=simulated,
        test_runs=test_runs,
        tests_included=include_tests,
        idle_minutes=idle_minutes,
        scenes=scene_stats(session, study, now - timedelta(minutes=idle_minutes), include_tests),
        enrolment=enrolment_over_time(session, study, include_tests),
    )


def scene_stats(session: Session, study: m.Study, idle_since: datetime, include_tests: bool = False) -> list[SceneStats]:
    counts = {
        row.scene_pk: row
        for row in session.execute(
            select(
                m.ArrangementRow.scene_pk,
                func.count().filter(m.ArrangementRow.state == "submitted").label("submitted"),
                func.count().filter(m.ArrangementRow.state == "draft", m.ArrangementRow.revision > 0).label("drafts"),
            )
            .join(m.ParticipantRow, m.ParticipantRow.id == m.ArrangementRow.participant_id)
            .where(_of_study(study, include_tests))
            .group_by(m.ArrangementRow.scene_pk)
        )
    }
    medians = median_seconds_per_scene(session, study, include_tests)
    stopped = stopped_at_scene(session, study, idle_since, include_tests)
    out = []
    for link in study.scene_links:  # the study's scenes, not its participants
        row = counts.get(link.scene_pk)
        waiting, dropped = stopped.get(link.position, (0, 0))
        out.append(
            SceneStats(
                scene=link.scene.scene_id,
                title=link.scene.definition.get("title", link.scene.scene_id),
                position=link.position,
                submitted=row.submitted if row else 0,
                drafts=row.drafts if row else 0,
                median_seconds=medians.get(link.scene_pk),
                stopped_here=waiting,
                dropped_here=dropped,
            )
        )
    return out


def median_seconds_per_scene(session: Session, study: m.Study, include_tests: bool = False) -> dict[int, float]:
    """Scene -> median time participants took for it: from their previous submission (or from
    enrolling, for their first scene) to submitting this one."""
    submitted_at = epoch_seconds(session, m.ArrangementRow.updated_at)
    steps = (
        select(
            m.ArrangementRow.scene_pk.label("scene_pk"),
            (
                submitted_at
                - func.coalesce(
                    func.lag(submitted_at).over(partition_by=m.ArrangementRow.participant_id, order_by=submitted_at),
                    epoch_seconds(session, m.ParticipantRow.started_at),
                )
            ).label("seconds"),
        )
        .join(m.ParticipantRow, m.ParticipantRow.id == m.ArrangementRow.participant_id)
        .where(_of_study(study, include_tests), m.ArrangementRow.state == "submitted")
    ).subquery()
    ranked = select(
        steps.c.scene_pk,
        steps.c.seconds,
        func.row_number().over(partition_by=steps.c.scene_pk, order_by=steps.c.seconds).label("rank"),
        func.count().over(partition_by=steps.c.scene_pk).label("n"),
    ).subquery()
    # The middle one (odd n) or the mean of the middle two (even n); integer division in both databases.
    middle = or_(ranked.c.rank == (ranked.c.n + 1) // 2, ranked.c.rank == (ranked.c.n + 2) // 2)
    rows = session.execute(select(ranked.c.scene_pk, func.avg(ranked.c.seconds)).where(middle).group_by(ranked.c.scene_pk))
    return {scene_pk: round(float(seconds), 1) for scene_pk, seconds in rows}  # julianday keeps about 1 ms


def stopped_at_scene(
    session: Session, study: m.Study, idle_since: datetime, include_tests: bool = False
) -> dict[int, tuple[int, int]]:
    """Scene position -> (unfinished participants whose first scene not yet submitted is this one,
    those of them idle since `idle_since` or abandoned: the drop-outs)."""
    done = exists().where(
        m.ArrangementRow.participant_id == m.ParticipantRow.id,
        m.ArrangementRow.scene_pk == m.StudyScene.scene_pk,
        m.ArrangementRow.state == "submitted",
    )
    last_save = (
        select(func.max(m.ArrangementRow.updated_at))
        .where(m.ArrangementRow.participant_id == m.ParticipantRow.id, m.ArrangementRow.revision > 0)
        .correlate(m.ParticipantRow)
        .scalar_subquery()
    )
    active = func.coalesce(last_save, m.ParticipantRow.started_at)
    per_participant = (
        select(
            func.min(m.StudyScene.position).label("position"),
            case((or_(m.ParticipantRow.state == "abandoned", active < idle_since), 1), else_=0).label("idle"),
        )
        .join(m.StudyScene, m.StudyScene.study_id == m.ParticipantRow.study_id)
        .where(_of_study(study, include_tests), m.ParticipantRow.state != "finished", ~done)
        .group_by(m.ParticipantRow.id, m.ParticipantRow.state, m.ParticipantRow.started_at)
    ).subquery()
    rows = session.execute(
        select(per_participant.c.position, func.count(), func.sum(per_participant.c.idle)).group_by(per_participant.c.position)
    )
    return {position: (count, int(idle or 0)) for position, count, idle in rows}


def enrolment_over_time(session: Session, study: m.Study, include_tests: bool = False) -> list[EnrolmentBucket]:
    """Enrolments and finishes per time bucket, with running totals, oldest first."""
    of_study = _of_study(study, include_tests)
    started = _whole_seconds(session, m.ParticipantRow.started_at)
    first, last = session.execute(select(func.min(started), func.max(started)).where(of_study)).one()
    if first is None:
        return []
    width = next((w for w in BUCKET_SECONDS if (last - first) / w < MAX_BUCKETS), BUCKET_SECONDS[-1])
    finished = _whole_seconds(session, m.ParticipantRow.finished_at)
    size: ColumnClause[int] = literal_column(str(int(width)))  # inline: PostgreSQL groups by the very expression selected
    enrolled = dict(session.execute(select(started // size, func.count()).where(of_study).group_by(started // size)).all())
    finishes = dict(
        session.execute(
            select(finished // size, func.count())
            .where(of_study, m.ParticipantRow.finished_at.is_not(None))
            .group_by(finished // size)
        ).all()
    )
    buckets = sorted(set(enrolled) | set(finishes))
    total_enrolled = np.cumsum([enrolled.get(b, 0) for b in buckets])
    total_finished = np.cumsum([finishes.get(b, 0) for b in buckets])
    return [
        EnrolmentBucket(
            at=datetime.fromtimestamp(b * width, timezone.utc),
            bucket_seconds=width,
            enrolled=enrolled.get(b, 0),
            finished=finishes.get(b, 0),
            total_enrolled=int(e),
            total_finished=int(f),
        )
        for b, e, f in zip(buckets, total_enrolled, total_finished)
    ]


# --- participants ----------------------------------------------------------------------------


# Columns the participant list sorts by (`sort`), each an ORDER BY expression of the query in
# participant_page; a participant without a value (no save yet, not finished) comes last in both
# directions, and enrolment order breaks ties.
SORT_COLUMNS: tuple[str, ...] = get_args(ParticipantSort)


def time_taken_seconds(session: Session) -> Seconds:
    """Seconds from enrolling to finishing, in SQL (NULL until finished)."""
    return epoch_seconds(session, m.ParticipantRow.finished_at) - epoch_seconds(session, m.ParticipantRow.started_at)


def participant_page(
    session: Session,
    study: m.Study,
    q: str = "",
    state: str | None = None,
    offset: int = 0,
    limit: int | None = None,
    sort: str | None = None,
    descending: bool = False,
    test_run: bool | None = None,
) -> tuple[int, list[ParticipantSummary]]:
    """(how many match, the participants of [offset, offset + limit) in enrolment order or by
    `sort`, one of SORT_COLUMNS), with each one's submitted scenes and last save, in two queries.
    `q` matches a part of the participant id or the external id, ignoring case; `test_run`: only
    researchers' test runs (True), none of them (False), or everyone (None: test runs are marked)."""
    where = [_of_study(study)]
    if test_run is not None:
        where.append(m.ParticipantRow.test_run.is_(test_run))
    if q:
        pattern = q.lower()
        where.append(
            or_(
                func.lower(m.ParticipantRow.public_id).contains(pattern, autoescape=True),
                func.lower(m.ParticipantRow.external_id).contains(pattern, autoescape=True),
            )
        )
    if state:
        where.append(m.ParticipantRow.state == state)
    total = session.scalar(select(func.count()).select_from(m.ParticipantRow).where(*where)) or 0
    progress = (
        select(
            m.ArrangementRow.participant_id,
            func.count().filter(m.ArrangementRow.state == "submitted").label("submitted"),
            func.max(m.ArrangementRow.updated_at).filter(m.ArrangementRow.revision > 0).label("last_saved_at"),
        ).group_by(m.ArrangementRow.participant_id)
    ).subquery()
    order = []
    if sort is not None:
        column = _sort_expression(session, sort, progress)
        order.append((column.desc() if descending else column.asc()).nulls_last())
    query = (
        select(m.ParticipantRow, progress.c.submitted, progress.c.last_saved_at)
        .outerjoin(progress, progress.c.participant_id == m.ParticipantRow.id)
        .where(*where)
        .order_by(*order, m.ParticipantRow.id)
        .offset(offset)
        .limit(limit)
    )
    scenes_total = len(study.scene_links)
    return total, [
        ParticipantSummary(
            participant_id=p.public_id,
            external_id=p.external_id,
            prolific_study_id=p.prolific_study_id,
            prolific_session_id=p.prolific_session_id,
            state=p.state,
            simulated=p.simulated,
            test_run=p.test_run,
            consent_version=p.consent_version,
            started_at=p.started_at,
            finished_at=p.finished_at,
            last_saved_at=_aware(last_saved_at),
            scenes_submitted=submitted or 0,
            scenes_total=scenes_total,
        )
        for p, submitted, last_saved_at in session.execute(query)
    ]


def _sort_expression(session: Session, sort: str, progress: Subquery) -> SQLCoreOperations[object]:
    columns: dict[str, SQLCoreOperations[object]] = {
        "participant_id": m.ParticipantRow.public_id,
        "external_id": m.ParticipantRow.external_id,
        "state": m.ParticipantRow.state,
        "started_at": m.ParticipantRow.started_at,
        "finished_at": m.ParticipantRow.finished_at,
        "last_saved_at": progress.c.last_saved_at,
        "scenes_submitted": func.coalesce(progress.c.submitted, 0),
        "time_taken": time_taken_seconds(session),
    }
    if sort not in columns:
        raise crud.InvalidInput(("query", "sort"), f"cannot sort by {sort!r}; one of: {', '.join(SORT_COLUMNS)}")
    return columns[sort]


def _aware(value: datetime | None) -> datetime | None:
    """An aggregate (max) bypasses the column type: SQLite answers text or a naive UTC time."""
    if isinstance(value, str):
        value = datetime.fromisoformat(value)
    if value is not None and value.tzinfo is None:
        value = value.replace(tzinfo=timezone.utc)
    return value


def participant_arrangements(session: Session, study: m.Study, public_id: str) -> ParticipantArrangements:
    participant = crud.get_participant(session, study, public_id)
    total, rows = participant_page(session, study, q=public_id)
    summary = next(row for row in rows if row.participant_id == public_id)
    arrangements = session.scalars(
        select(m.ArrangementRow)
        .join(m.StudyScene, and_(m.StudyScene.scene_pk == m.ArrangementRow.scene_pk, m.StudyScene.study_id == study.id))
        .where(m.ArrangementRow.participant_id == participant.id, m.ArrangementRow.revision > 0)
        .order_by(m.StudyScene.position)
    )
    return ParticipantArrangements(
        participant=summary,
        arrangements=[
            {
                "scene": a.scene.scene_id,
                "scene_version": a.scene.version,
                "state": a.state,
                "revision": a.revision,
                "updated_at": a.updated_at,
                "placements": [_placement(p) for p in a.placements],
            }
            for a in arrangements
        ],
    )


def _placement(p: m.PlacementRow) -> Placement:
    return Placement(object=p.object_id, x=p.x, y=p.y, z=p.z, yaw=p.yaw, placed=p.placed)


def consent_versions(session: Session, study: m.Study) -> list[ConsentVersionOut]:
    agreed = dict(
        session.execute(
            select(m.ParticipantRow.consent_version, func.count())
            .where(_of_study(study, include_tests=False))
            .group_by(m.ParticipantRow.consent_version)
        ).all()
    )
    return [
        ConsentVersionOut(version=c.version, text=c.text, created_at=c.created_at, participants=agreed.get(c.version, 0))
        for c in study.consent_versions
    ]


# --- one scene's overlay ---------------------------------------------------------------------


def scene_overlay(
    session: Session, study: m.Study, scene_id: str, data_dir: Path, include_drafts: bool = False, include_tests: bool = False
) -> SceneOverlay:
    """Every participant's placed position of each object of the scene (submitted arrangements,
    or drafts too; researchers' test runs only with `include_tests`), the mean pose per object
    and, when the study has a truth sidecar, each participant's ideal of the scene."""
    link = next((s for s in study.scene_links if s.scene.scene_id == scene_id), None)
    if link is None:
        raise crud.NotFound(f"no scene {scene_id!r} in study {study.name!r}")
    states = ("submitted", "draft") if include_drafts else ("submitted",)
    rows = session.execute(
        select(m.PlacementRow.object_id, m.PlacementRow.x, m.PlacementRow.y, m.PlacementRow.yaw, m.ParticipantRow.public_id)
        .join(m.ArrangementRow, m.ArrangementRow.id == m.PlacementRow.arrangement_id)
        .join(m.ParticipantRow, m.ParticipantRow.id == m.ArrangementRow.participant_id)
        .where(
            _of_study(study, include_tests),
            m.ArrangementRow.scene_pk == link.scene_pk,
            m.ArrangementRow.state.in_(states),
            m.PlacementRow.placed.is_(True),
        )
        .order_by(m.PlacementRow.object_id, m.ParticipantRow.id)
    ).all()
    scene = crud.scene_of(link.scene)
    placed = _columns([r.object_id for r in rows], [(r.x, r.y, r.yaw) for r in rows], [r.public_id for r in rows])
    participants = sorted({row.public_id for row in rows})
    ideals = _ideals(session, study, scene_id, data_dir, participants)
    return SceneOverlay(
        study=study.name,
        scene=scene.model_dump(mode="json"),
        participants=len(participants),
        objects=[_object_overlay(o.id, o.name, placed.get(o.id), ideals.get(o.id)) for o in scene.objects],
        has_ideals=bool(ideals),
    )


def _columns(objects: list[str], poses: list[tuple[float, float, float]], who: list[str]) -> dict[str, ObjectPoses]:
    """object id -> (an n x 3 array of x, y, yaw, the participant of each row); rows ordered by object."""
    if not objects:
        return {}
    ids, array = np.array(objects), np.array(poses, dtype=float)
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(ids)]
    return {str(ids[s]): (array[s:e], who[s:e]) for s, e in zip(starts, ends)}


def _object_overlay(object_id: str, name: str, placed: ObjectPoses | None, ideal: ObjectPoses | None) -> ObjectOverlay:
    poses, who = placed if placed is not None else (np.zeros((0, 3)), [])
    ideal_poses, ideal_who = ideal if ideal is not None else (np.zeros((0, 3)), [])
    return ObjectOverlay(
        object=object_id,
        name=name,
        participants=who,
        x=poses[:, 0].round(4).tolist(),
        y=poses[:, 1].round(4).tolist(),
        yaw=poses[:, 2].round(4).tolist(),
        mean=_mean_pose(poses),
        ideal_participants=ideal_who,
        ideal_x=ideal_poses[:, 0].round(4).tolist(),
        ideal_y=ideal_poses[:, 1].round(4).tolist(),
        ideal_mean=_mean_pose(ideal_poses),
    )


def _mean_pose(poses: np.ndarray) -> tuple[float, float, float] | None:
    """Mean x, y and the circular mean of yaw (angles of 3.1 and -3.1 average to pi, not 0)."""
    if not len(poses):
        return None
    yaw = float(np.arctan2(np.sin(poses[:, 2]).mean(), np.cos(poses[:, 2]).mean()))
    return round(float(poses[:, 0].mean()), 4), round(float(poses[:, 1].mean()), 4), round(yaw, 4)


def _ideals(session: Session, study: m.Study, scene_id: str, data_dir: Path, participants: list[str]) -> dict[str, ObjectPoses]:
    """object id -> (ideal x, y, yaw of each shown participant the sidecar knows, who)."""
    sidecar = study_sidecar(data_dir, study.name)
    if sidecar is None or not participants:
        return {}
    external = dict(
        session.execute(
            select(m.ParticipantRow.public_id, m.ParticipantRow.external_id).where(
                _of_study(study), m.ParticipantRow.public_id.in_(participants)
            )
        ).all()
    )
    found = ((pid, sidecar.find(pid, external.get(pid))) for pid in participants)
    rows = sorted(
        (p.object, (p.x, p.y, p.yaw), pid) for pid, truth in found if truth is not None for p in truth.ideal.get(scene_id, [])
    )
    return _columns([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows])


_sidecars: dict[Path, tuple[float, StudyTruth | None]] = {}


def study_sidecar(data_dir: Path, study: str) -> StudyTruth | None:
    """The study's truth sidecar (where `tidysim simulate` writes it) or None; parsed once per
    change of the file. A file that does not parse counts as none: the overlay stays readable."""

    path = study_sidecar_path(data_dir, study)
    try:
        mtime = path.stat().st_mtime
    except OSError:
        return None
    cached = _sidecars.get(path)
    if cached is None or cached[0] != mtime:
        try:
            cached = (mtime, load_study_truth(path))
        except ValueError:
            cached = (mtime, None)
        _sidecars[path] = cached
    return cached[1]
