"""Study logic on top of the tables: the one place that reads and writes them. Routes, the CLI and
the importer call these functions; they raise the errors below, which the app maps to 4xx."""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any, Protocol

from sqlalchemy import bindparam, delete, func, insert, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server import models as m
from server.db import write_if_free
from server.schemas import SaveIn, SaveOut, StudyIn, StudyPatch
from server.security import hash_secret, matches, new_public_id, new_secret
from sim_scenes.catalog import Catalogue, load_catalogue, mesh_file_problems, same_definition
from sim_scenes.dataset import Placement
from sim_scenes.schema import Scene

# --- errors ---------------------------------------------------------------------------------


class NotFound(LookupError):
    pass


class Conflict(RuntimeError):
    pass


class Unauthorised(PermissionError):
    """Credentials that are unknown or revoked (checked outside a route's dependencies)."""


class Forbidden(PermissionError):
    """A valid credential that does not reach this (e.g. a study-scoped key and the audit log)."""


class InvalidInput(ValueError):
    """Bad input that the request schema alone cannot catch; `loc` names the field."""

    def __init__(self, loc: Sequence[str | int], msg: str) -> None:
        super().__init__(msg)
        self.loc, self.msg = tuple(loc), msg


# --- researcher keys and audit ----------------------------------------------------------------


def create_api_key(session: Session, name: str, studies: Sequence[str] | None = None) -> str:
    """A new researcher key (shown once). `studies`: the only studies it reaches; None: all."""
    return new_api_key(session, name, studies)[1]


def new_api_key(session: Session, name: str, studies: Sequence[str] | None = None) -> tuple[m.ApiKey, str]:
    """create_api_key's row and secret (the secret is not stored, only its hash)."""
    secret = new_secret("tsk_")
    row = m.ApiKey(name=name, key_hash=hash_secret(secret), studies=_key_scope(studies))
    session.add(row)
    session.flush()
    return row, secret


def _key_scope(studies: Sequence[str] | None) -> list[str] | None:
    """The stored scope of a key: its study names, sorted and once each; None: an admin key."""
    if studies is not None and not studies:
        raise InvalidInput(
            ("body", "studies"), "a key scoped to no study reaches nothing: name a study, or none for an admin key"
        )
    return sorted(set(studies)) if studies is not None else None


def list_api_keys(session: Session) -> list[m.ApiKey]:
    return list(session.scalars(select(m.ApiKey).order_by(m.ApiKey.id)))


def revoke_api_key(session: Session, key_id: int) -> m.ApiKey:
    """Revoke one key by its id (a revoked key stays revoked: revoking it again changes nothing)."""
    row = session.get(m.ApiKey, key_id)
    if row is None:
        raise NotFound(f"no researcher key {key_id}")
    if row.revoked_at is None:
        row.revoked_at = m.utcnow()
        session.flush()
    return row


def rescope_api_key(session: Session, key_id: int, studies: Sequence[str] | None, caller_id: int | None) -> m.ApiKey:
    """Change the studies a live key reaches (None: every study, an admin key). The caller's own
    key cannot change its reach: an admin narrowing itself would lose the keys page."""
    row = session.get(m.ApiKey, key_id)
    if row is None:
        raise NotFound(f"no researcher key {key_id}")
    if row.revoked_at is not None:
        raise Conflict(f"key {key_id} ({row.name}) is revoked: create a new key instead")
    if row.id == caller_id:
        raise Conflict("a key cannot change its own reach: use another admin key, or create a scoped key")
    row.studies = _key_scope(studies)
    session.flush()
    return row


def revoke_api_keys(session: Session, name: str) -> int:
    keys = session.scalars(select(m.ApiKey).where(m.ApiKey.name == name, m.ApiKey.revoked_at.is_(None))).all()
    for key in keys:
        key.revoked_at = m.utcnow()
    return len(keys)


@dataclass(frozen=True)
class Researcher:
    """Who a valid researcher key belongs to (read with one prebuilt Core query: every
    researcher request and every /predict checks a key). `studies` is None for an admin key,
    else the only study names it reaches: any other study is answered as if it did not exist."""

    name: str
    studies: frozenset[str] | None = None
    key_id: int | None = None  # the ApiKey row (the key list marks the caller's own)
    last_used_at: datetime | None = None  # as stored when the key was checked (before this use)

    def may(self, study: str) -> bool:
        return self.studies is None or study in self.studies

    def require_admin(self, what: str) -> None:
        if self.studies is not None:
            raise Forbidden(f"{what} needs an admin key; this key reaches only: {', '.join(sorted(self.studies))}")


_LIVE_KEY = select(m.ApiKey.id, m.ApiKey.name, m.ApiKey.key_hash, m.ApiKey.studies, m.ApiKey.last_used_at).where(
    m.ApiKey.key_hash == bindparam("key_hash"), m.ApiKey.revoked_at.is_(None)
)


def researcher_for_key(session: Session, secret: str) -> Researcher | None:
    """The live key's holder, or None. Its use is recorded (`note_key_use`)."""
    digest = hash_secret(secret)
    row = session.connection().execute(_LIVE_KEY, {"key_hash": digest}).first()
    if row is None or not hmac.compare_digest(digest, row.key_hash):
        return None
    key = Researcher(row.name, frozenset(row.studies) if row.studies is not None else None, row.id, row.last_used_at)
    note_key_use(session, key)
    return key


# A key's last use is written at most once per interval: most requests only compare the stored
# time they read anyway with the clock (no write, no extra query).
KEY_USE_INTERVAL = timedelta(minutes=1)
_key_use_lock = threading.Lock()
_key_use_noted: dict[tuple[str, int], datetime] = {}  # (database, key id) -> when this process last wrote it

# The Table of the metadata: declarative types `__table__` as a FromClause, which update() does not take.
_api_keys = m.Base.metadata.tables[m.ApiKey.__tablename__]
# The row is skipped when another transaction holds it (PostgreSQL; SQLite ignores FOR UPDATE):
# a use is worth no wait. The condition repeats the stored time's check, so of the processes
# that read the same old time only the first one writes.
_KEY_DUE = (
    select(_api_keys.c.id)
    .where(
        _api_keys.c.id == bindparam("key_id"),
        or_(
            _api_keys.c.last_used_at.is_(None),
            _api_keys.c.last_used_at < bindparam("due_before", type_=_api_keys.c.last_used_at.type),
        ),
    )
    .with_for_update(skip_locked=True)
    .scalar_subquery()
)
_NOTE_KEY_USE = (
    update(_api_keys).where(_api_keys.c.id == _KEY_DUE).values(last_used_at=bindparam("now", type_=_api_keys.c.last_used_at.type))
)


def key_use_clock() -> datetime:
    return m.utcnow()


def note_key_use(session: Session, key: Researcher) -> bool:
    """Record that `key` authenticated a request, if its stored last use is a minute old or more
    (`KEY_USE_INTERVAL`), in a short transaction of its own that never waits for the database
    (`db.write_if_free`): when the database is busy or the write fails, the request goes on and
    a later one records the use. Returns whether it was written now."""
    now = key_use_clock()
    due_before = now - KEY_USE_INTERVAL
    if key.key_id is None or (key.last_used_at is not None and key.last_used_at >= due_before):
        return False
    engine = session.get_bind().engine
    noted = (str(engine.url), key.key_id)
    with _key_use_lock:  # concurrent requests that read the same old time: one writes
        if _key_use_noted.get(noted, datetime.min.replace(tzinfo=timezone.utc)) >= due_before:
            return False
        _key_use_noted[noted] = now
    written = write_if_free(
        engine,
        lambda conn: conn.execute(_NOTE_KEY_USE, {"key_id": key.key_id, "due_before": due_before, "now": now}).rowcount == 1,
    )
    if not written:  # skipped (busy, locked row, failed), or another process wrote it first
        with _key_use_lock:  # the next request tries again (or reads the newer time and stops)
            if _key_use_noted.get(noted) == now:
                del _key_use_noted[noted]
    return written


def audit(session: Session, actor: str, action: str, target: str = "") -> None:
    session.add(m.AuditEvent(actor=actor, action=action, target=target))


def audit_events(session: Session, limit: int) -> list[m.AuditEvent]:
    return list(session.scalars(select(m.AuditEvent).order_by(m.AuditEvent.id.desc()).limit(limit)))


# --- scenes -----------------------------------------------------------------------------------


def _scene_hash(definition: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(definition, sort_keys=True).encode()).hexdigest()


def _digest_at(scene: Scene, version: int) -> str:
    return _scene_hash(scene.model_copy(update={"version": version}).model_dump(mode="json"))


def store_scene(session: Session, scene: Scene) -> m.SceneDefinition:
    """The stored row of this definition, created if new. The database assigns versions: when
    the typed (id, version) holds a different definition, the row of an earlier version with
    exactly this definition is reused, else it is stored as the id's next version. So a lab's
    scene never fails to store because another with its id came first (see `row.version`)."""
    rows = session.scalars(select(m.SceneDefinition).where(m.SceneDefinition.scene_id == scene.id)).all()
    by_version = {row.version: row for row in rows}
    typed = by_version.get(scene.version)
    if typed is not None and typed.content_hash == _digest_at(scene, typed.version):
        return typed
    if typed is not None:
        same = next((row for row in rows if row.content_hash == _digest_at(scene, row.version)), None)
        if same is not None:
            return same
        scene = scene.model_copy(update={"version": max(by_version) + 1})
    definition = scene.model_dump(mode="json")
    row = m.SceneDefinition(scene_id=scene.id, version=scene.version, definition=definition, content_hash=_scene_hash(definition))
    session.add(row)
    session.flush()
    return row


def catalogue(session: Session) -> Catalogue:
    """Every scene a study can be made of: the bundled ones, those in the scene folders of the
    settings the session was made with (`db.session_factory`) and those added to the database
    (`tidysim scenes add`; of an id, the version added last)."""
    rows = session.execute(
        select(m.SceneDefinition.id, m.SceneDefinition.scene_id, m.SceneDefinition.version, m.SceneDefinition.content_hash)
        .where(m.SceneDefinition.catalogued_at.is_not(None))
        .order_by(m.SceneDefinition.catalogued_at, m.SceneDefinition.id)
    ).all()
    latest = {row.scene_id: row for row in rows}
    added = ((stored_scene(session, row.id, row.content_hash), f"database v{row.version}") for row in latest.values())
    return load_catalogue(session.info.get("scene_dirs", ())).merged(added)


def add_to_catalogue(session: Session, scene: Scene) -> m.SceneDefinition:
    """Store a scene in the database's catalogue, so every server on this database has it. Its
    id may not name a different bundled (or, on this host, folder) scene: that is a Conflict."""
    row = store_scene(session, scene)
    row.catalogued_at = m.utcnow()
    session.flush()
    problem = catalogue(session).problems.get(scene.id)
    if problem is not None:
        raise Conflict(problem)  # the caller's transaction rolls the row back
    return row


def catalogue_scene(session: Session, scene_id: str) -> Scene:
    try:
        return catalogue(session).get(scene_id)
    except KeyError as exc:
        raise NotFound(exc.args[0]) from None


def scene_of(row: m.SceneDefinition) -> Scene:
    return Scene.model_validate(row.definition)


# --- studies ----------------------------------------------------------------------------------


# The status of a study while `tidysim import` stages it (server/datasets.py): every read path
# leaves it out, so a half-imported study is never seen.
IMPORTING = "importing"


def get_study(session: Session, name: str) -> m.Study:
    study = session.scalar(select(m.Study).where(m.Study.name == name, m.Study.status != IMPORTING))
    if study is None:
        raise NotFound(f"no study named {name!r}")
    return study


def _set_scenes(session: Session, study: m.Study, scenes: list[m.SceneDefinition]) -> None:
    if len({s.scene_id for s in scenes}) != len(scenes):
        raise InvalidInput(("body", "scenes"), "a scene appears twice in the study")
    study.scene_links.clear()
    session.flush()
    study.scene_links.extend(m.StudyScene(position=i, scene=s) for i, s in enumerate(scenes))


def create_study(session: Session, data: StudyIn, scenes: list[Scene] | None = None) -> m.Study:
    """Create a study; scenes come from the catalogue (`catalogue`) unless given (e.g. by an
    imported dataset)."""
    if session.scalar(select(m.Study.id).where(m.Study.name == data.name)) is not None:
        raise Conflict(f"a study named {data.name!r} already exists (or is being imported)")
    if scenes:
        _check_given_scenes(session, scenes)
    scene_defs = scenes or _catalogue_scenes(session, data.scenes)
    fields = data.model_dump(exclude={"scenes", "redirect_url"})
    study = m.Study(**fields, redirect_url=str(data.redirect_url) if data.redirect_url else None)
    session.add(study)
    _set_scenes(session, study, [store_scene(session, s) for s in scene_defs])
    study.consent_versions.append(m.ConsentVersionRow(version=1, text=study.consent_text or ""))
    session.flush()
    return study


def _check_given_scenes(session: Session, scenes: list[Scene]) -> None:
    """A dataset's own scenes (an import): only mesh file paths a scene may name (its folder is
    not here: `mesh_file_problems`), and one id one scene: an id of the catalogue (bundled,
    scene folder or database) stands for that scene, or one of its stored versions."""
    found = catalogue(session)
    for scene in scenes:
        for _, problem in mesh_file_problems(scene):
            raise InvalidInput(("body", "scenes"), problem)
        if scene.id in found.problems:
            raise InvalidInput(("body", "scenes"), found.problems[scene.id])
        held = found.entries.get(scene.id)
        if held is None or same_definition(held.scene, scene):
            continue
        rows = session.execute(
            select(m.SceneDefinition.content_hash, m.SceneDefinition.version).where(m.SceneDefinition.scene_id == scene.id)
        ).all()
        if not any(row.content_hash == _digest_at(scene, row.version) for row in rows):
            raise InvalidInput(
                ("body", "scenes"),
                f"scene {scene.id!r} differs from the {held.source} scene of that id: an id names one scene "
                f"in studies, datasets and predictions; give the file's scene an id of its own (its `id` "
                f"and the study's and arrangements' mentions of it)",
            )


def _catalogue_scenes(session: Session, scene_ids: list[str]) -> list[Scene]:
    found = catalogue(session)
    scenes = []
    for index, scene_id in enumerate(scene_ids):
        try:
            scenes.append(found.get(scene_id))
        except KeyError as exc:
            raise InvalidInput(("body", "scenes", index), exc.args[0]) from None
    return scenes


def update_study(session: Session, study: m.Study, patch: StudyPatch) -> m.Study:
    changes = patch.model_dump(exclude_unset=True)
    if "scenes" in changes:
        if study.participants:
            raise Conflict("the scene list cannot change once participants have enrolled")
        scenes = _catalogue_scenes(session, changes.pop("scenes"))
        _set_scenes(session, study, [store_scene(session, s) for s in scenes])
    if "redirect_url" in changes:
        changes["redirect_url"] = str(changes["redirect_url"]) if changes["redirect_url"] else None
    if "consent_text" in changes and changes["consent_text"] != study.consent_text:
        add_consent_version(session, study, changes["consent_text"])
    for key, value in changes.items():
        setattr(study, key, value)
    session.flush()
    return study


def add_consent_version(session: Session, study: m.Study, text: str) -> m.ConsentVersionRow:
    """A new consent text: the study's next version (participants enrolling from now on agree to
    it; those before keep the version they agreed to). Two edits at once meet the unique
    constraint: one of them is a Conflict."""
    row = m.ConsentVersionRow(version=consent_version_of(session, study) + 1, text=text)
    study.consent_versions.append(row)
    session.flush()
    return row


def consent_version_of(session: Session, study: m.Study) -> int:
    """The study's current consent version (0 for a study without any, never the case once made)."""
    return session.scalar(select(func.max(m.ConsentVersionRow.version)).where(m.ConsentVersionRow.study_id == study.id)) or 0


def ensure_study(session: Session, name: str, scene_ids: list[str], **fields: Any) -> m.Study:
    """The study with this name, created from catalogue scenes if it does not exist yet."""
    try:
        return get_study(session, name)
    except NotFound:
        return create_study(session, StudyIn(name=name, scenes=scene_ids, **fields))


def list_studies(session: Session) -> list[m.Study]:
    return list(session.scalars(select(m.Study).where(m.Study.status != IMPORTING).order_by(m.Study.id)))


@dataclass(frozen=True)
class ParticipantCount:
    """A study's participants: researchers' test runs ("Try the study") counted apart."""

    participants: int = 0
    test_runs: int = 0


def participant_counts(session: Session, studies: Sequence[m.Study]) -> dict[int, ParticipantCount]:
    """Study id -> its participants and, apart, its test runs, for all `studies` in one query."""
    rows = session.execute(
        select(
            m.ParticipantRow.study_id,
            func.count().filter(m.ParticipantRow.test_run.is_(False)),
            func.count().filter(m.ParticipantRow.test_run.is_(True)),
        )
        .where(m.ParticipantRow.study_id.in_([s.id for s in studies]))
        .group_by(m.ParticipantRow.study_id)
    ).all()
    counts = {study_id: ParticipantCount(real, tests) for study_id, real, tests in rows}
    return {s.id: counts.get(s.id, ParticipantCount()) for s in studies}


def participant_count(session: Session, study: m.Study) -> int:
    """The study's participants, researchers' test runs left out."""
    return participant_counts(session, [study])[study.id].participants


# --- participants -----------------------------------------------------------------------------


@dataclass(frozen=True)
class ProlificIds:
    """Prolific's study and session ids from the study link, kept for the export."""

    study_id: str | None = None
    session_id: str | None = None


CONSENT_CHANGED = "the consent text has changed since this page was opened; please reload the page and read it again"
ALREADY_ENROLLED = (
    "this participant id has already enrolled in the study. To continue, open the study link in the "
    "browser you started in; on another device, ask the researcher for a resume link"
)


def enrol(
    session: Session,
    study: m.Study,
    external_id: str | None,
    simulated: bool = False,
    *,
    resume_token: str | None = None,
    prolific: ProlificIds = ProlificIds(),
    consent_version: int | None = None,
    test_run: str | None = None,
) -> tuple[m.ParticipantRow, str, bool]:
    """Returns (participant, new token, created). An external id that is already enrolled gets
    its participant back only with one of that participant's tokens (`resume_token`, kept by the
    browser that enrolled): an id travels in links and is no credential. `consent_version`: the
    version the participant read; if the consent has changed since, nobody is enrolled.
    `test_run`: the participant id of a researcher's test run (a claimed test-run ticket,
    `create_test_run`), enrolled as a participant would be, also while the study is closed."""
    if consent_version is not None and consent_version != consent_version_of(session, study):
        raise Conflict(CONSENT_CHANGED)
    if test_run is not None:
        participant = _new_participant(session, study, None, False, ProlificIds(), test_run=True, public_id=test_run)
        return participant, add_token(session, participant), True
    if study.status != "open":
        raise Conflict(f"study {study.name!r} is closed to new participants")
    existing = _by_external_id(session, study, external_id)
    if existing is None:
        try:
            with session.begin_nested():
                participant = _new_participant(session, study, external_id, simulated, prolific)
        except IntegrityError:  # the same external id enrolled concurrently
            existing = _by_external_id(session, study, external_id)
            if existing is None:
                raise
        else:
            return participant, add_token(session, participant), True
    holder = participant_for_token(session, resume_token) if resume_token else None
    if holder is None or holder.id != existing.id:
        raise Conflict(ALREADY_ENROLLED)
    return existing, add_token(session, existing), False


def add_token(session: Session, participant: m.ParticipantRow) -> str:
    """A new working token of the participant (shown once, stored hashed)."""
    token = new_secret("tsp_")
    session.add(m.ParticipantToken(participant_id=participant.id, token_hash=hash_secret(token)))
    session.flush()
    return token


def resume_ticket(session: Session, participant: m.ParticipantRow) -> tuple[str, datetime]:
    """A one-time resume ticket for the participant's study link (`?resume=`), in the caller's
    write transaction: for a participant on a new device, issued by a researcher. Redeeming it
    gives the browser a new token of this participant (consent was given at enrolment)."""
    from server import handoffs  # noqa: PLC0415 keeps cryptography out of `tidysim --help`

    ticket = handoffs.add(session, "resume", participant.study.name, add_token(session, participant), handoffs.RESUME_TTL)
    return ticket, m.utcnow() + handoffs.RESUME_TTL


def create_test_run(session: Session, study: m.Study) -> tuple[str, str, datetime]:
    """A researcher's test run of the study, in the caller's write transaction: (the participant
    id it will have, a one-time ticket for the study link, its expiry). The link shows the study
    as a participant sees it, consent first, whether the study is open or not; agreeing enrols
    the test run (`enrol` with the claimed ticket), declining stores nothing."""
    from server import handoffs  # noqa: PLC0415 keeps cryptography out of `tidysim --help`

    public_id = new_public_id()
    ticket = handoffs.add(session, "test_run", study.name, public_id, handoffs.RESUME_TTL)
    return public_id, ticket, m.utcnow() + handoffs.RESUME_TTL


def _by_external_id(session: Session, study: m.Study, external_id: str | None) -> m.ParticipantRow | None:
    if external_id is None:
        return None
    return session.scalar(
        select(m.ParticipantRow).where(m.ParticipantRow.study_id == study.id, m.ParticipantRow.external_id == external_id)
    )


def _new_participant(
    session: Session,
    study: m.Study,
    external_id: str | None,
    simulated: bool,
    prolific: ProlificIds,
    test_run: bool = False,
    public_id: str | None = None,
) -> m.ParticipantRow:
    participant = m.ParticipantRow(
        public_id=public_id or new_public_id(),
        study_id=study.id,
        external_id=external_id,
        simulated=simulated,
        prolific_study_id=prolific.study_id,
        prolific_session_id=prolific.session_id,
        test_run=test_run,
        consent_version=consent_version_of(session, study) or None,
    )
    session.add(participant)
    session.flush()
    # One arrangement row per scene up front: saves then only ever lock and update a row.
    session.add_all(m.ArrangementRow(participant_id=participant.id, scene_pk=s.id) for s in study.scenes)
    session.flush()
    return participant


def participant_for_token(session: Session, token: str) -> m.ParticipantRow | None:
    digest = hash_secret(token)
    row = session.execute(
        select(m.ParticipantRow, m.ParticipantToken.token_hash)
        .join(m.ParticipantToken, m.ParticipantToken.participant_id == m.ParticipantRow.id)
        .where(m.ParticipantToken.token_hash == digest)
    ).one_or_none()
    if row is None or not matches(token, row.token_hash):
        return None
    return row.ParticipantRow


class Saver(Protocol):
    """What a save needs of its participant: an ORM Participant, or saver_for_token's row."""

    id: int
    state: str


_SAVER_FOR_TOKEN = (
    select(m.ParticipantRow.id, m.ParticipantRow.state, m.ParticipantToken.token_hash)
    .join(m.ParticipantToken, m.ParticipantToken.participant_id == m.ParticipantRow.id)
    .where(m.ParticipantToken.token_hash == bindparam("digest"))
)


def saver_for_token(session: Session, token: str) -> Saver | None:
    """participant_for_token for the autosave hot path: the same check, one prebuilt Core query
    for the two columns a save needs instead of an ORM Participant (profiled: 15 % of a save)."""
    row = session.connection().execute(_SAVER_FOR_TOKEN, {"digest": hash_secret(token)}).one_or_none()
    if row is None or not matches(token, row.token_hash):
        return None
    return row


def get_participant(session: Session, study: m.Study, public_id: str) -> m.ParticipantRow:
    participant = session.scalar(
        select(m.ParticipantRow).where(m.ParticipantRow.study_id == study.id, m.ParticipantRow.public_id == public_id)
    )
    if participant is None:
        raise NotFound(f"no participant {public_id!r} in study {study.name!r}")
    return participant


def delete_participant(session: Session, participant: m.ParticipantRow) -> None:
    session.delete(participant)
    session.flush()


# --- arrangements -----------------------------------------------------------------------------


def arrangement(session: Session, participant: m.ParticipantRow, scene_id: str, lock: bool = False) -> m.ArrangementRow:
    query = (
        select(m.ArrangementRow)
        .join(m.SceneDefinition, m.ArrangementRow.scene_pk == m.SceneDefinition.id)
        .where(m.ArrangementRow.participant_id == participant.id, m.SceneDefinition.scene_id == scene_id)
    )
    if lock:
        query = query.with_for_update(of=m.ArrangementRow)
    row = session.scalar(query)
    if row is None:
        raise NotFound(f"scene {scene_id!r} is not part of this participant's study")
    return row


def ordered_arrangements(participant: m.ParticipantRow) -> list[m.ArrangementRow]:
    order = {link.scene_pk: link.position for link in participant.study.scene_links}
    return sorted(participant.arrangements, key=lambda a: order.get(a.scene_pk, len(order)))


def next_arrangement(participant: m.ParticipantRow) -> m.ArrangementRow | None:
    return next((a for a in ordered_arrangements(participant) if a.state != "submitted"), None)


def validate_placements(scene: Scene, placements: list[Placement], require_all: bool) -> None:
    known = scene.objects_by_id
    seen: set[str] = set()
    for i, p in enumerate(placements):
        loc = ("body", "placements", i)
        if p.object not in known:
            raise InvalidInput((*loc, "object"), f"object {p.object!r} is not in scene {scene.id!r}")
        if p.object in seen:
            raise InvalidInput((*loc, "object"), f"object {p.object!r} appears twice")
        seen.add(p.object)
        if p.placed and not scene.surface.contains(p.x, p.y):
            axis = "x" if abs(p.x) > scene.surface.width / 2 else "y"
            raise InvalidInput(
                (*loc, axis),
                f"object {p.object!r} at ({p.x:.3f}, {p.y:.3f}) lies outside the surface "
                f"(|x| <= {scene.surface.width / 2:g}, |y| <= {scene.surface.depth / 2:g})",
            )
    if require_all:
        missing = sorted(known.keys() - {p.object for p in placements if p.placed})
        if missing:
            raise InvalidInput(("body", "placements"), f"every object must be placed; not placed: {', '.join(missing)}")


# The autosave statements, built once: constructing Core statements and sending them through the
# ORM session's execution path was most of a save's CPU (profiled: ~1.8 ms per save).
# The Tables of the metadata: declarative types `__table__` as a FromClause, which insert() does not take.
_placements = m.Base.metadata.tables[m.PlacementRow.__tablename__]
_arrangements = m.Base.metadata.tables[m.ArrangementRow.__tablename__]
_ARRANGEMENT_TO_SAVE = (
    select(
        m.ArrangementRow.id,
        m.ArrangementRow.state,
        m.ArrangementRow.seq,
        m.ArrangementRow.revision,
        m.ArrangementRow.scene_pk,
        m.SceneDefinition.content_hash,
    )
    .join(m.SceneDefinition, m.ArrangementRow.scene_pk == m.SceneDefinition.id)
    .where(m.ArrangementRow.participant_id == bindparam("participant_id"), m.SceneDefinition.scene_id == bindparam("scene_id"))
    .with_for_update(of=m.ArrangementRow)
)
_DELETE_PLACEMENTS = delete(_placements).where(_placements.c.arrangement_id == bindparam("arrangement"))
_INSERT_PLACEMENTS = insert(_placements)
_UPDATE_ARRANGEMENT = (
    update(_arrangements)
    .where(_arrangements.c.id == bindparam("arrangement"))
    .values(
        seq=bindparam("new_seq"),
        revision=bindparam("new_revision"),
        state=bindparam("new_state"),
        updated_at=bindparam("now", type_=_arrangements.c.updated_at.type),
    )
)


# A save may raise the stored seq by at most this much: a token sending the largest seq there is
# cannot leave its honest client below it (a jump to 2**31 - 1 would lock the scene for good). With
# 64-bit seqs, walking up to the schema's cap takes 2**53 / SEQ_STEP ~ 9e12 requests.
SEQ_STEP = 1000


def save_arrangement(session: Session, participant: Saver, scene_id: str, data: SaveIn, submit: bool) -> SaveOut:
    """Store a draft (or the final arrangement). Idempotent by `seq`: a save whose seq is not above
    the stored one changes nothing, so replays and out-of-order retries never go backwards.
    This is the hot path of a study (an autosave per drag), so it is a handful of prebuilt Core
    statements on one locked arrangement row rather than an ORM unit of work."""
    if participant.state == "finished":
        raise Conflict("this participant has already finished the study")
    conn = session.connection()
    row = conn.execute(_ARRANGEMENT_TO_SAVE, {"participant_id": participant.id, "scene_id": scene_id}).one_or_none()
    if row is None:
        raise NotFound(f"scene {scene_id!r} is not part of this participant's study")
    if data.seq <= row.seq:
        if submit and row.state != "submitted":
            raise Conflict(f"seq {data.seq} is not above the stored seq {row.seq}; submit with a newer seq")
        return SaveOut(seq=row.seq, revision=row.revision, applied=False, state=row.state)
    if data.seq > row.seq + SEQ_STEP:
        raise Conflict(f"seq {data.seq} jumps more than {SEQ_STEP} above the stored seq {row.seq}; continue from {row.seq + 1}")
    if row.state == "submitted":
        raise Conflict(f"scene {scene_id!r} has already been submitted")
    validate_placements(stored_scene(session, row.scene_pk, row.content_hash), data.placements, require_all=submit)
    state = "submitted" if submit else "draft"
    conn.execute(_DELETE_PLACEMENTS, {"arrangement": row.id})
    if data.placements:
        conn.execute(
            _INSERT_PLACEMENTS,
            [
                {"arrangement_id": row.id, "object_id": p.object, "x": p.x, "y": p.y, "z": p.z, "yaw": p.yaw, "placed": p.placed}
                for p in data.placements
            ],
        )
    conn.execute(
        _UPDATE_ARRANGEMENT,
        {"arrangement": row.id, "new_seq": data.seq, "new_revision": row.revision + 1, "new_state": state, "now": m.utcnow()},
    )
    return SaveOut(seq=data.seq, revision=row.revision + 1, applied=True, state=state)


def stored_scene(session: Session, scene_pk: int, digest: str) -> Scene:
    """Stored scene versions never change, so their parsed form is cached by content hash, in the
    dict the session factory shares with its sessions (db.session_factory; at most one entry per
    stored version)."""
    parsed: dict[str, Scene] = session.info.setdefault("parsed_scenes", {})
    if digest not in parsed:
        definition = session.scalar(select(m.SceneDefinition.definition).where(m.SceneDefinition.id == scene_pk))
        parsed[digest] = Scene.model_validate(definition)
    return parsed[digest]


def finish(session: Session, participant: m.ParticipantRow) -> m.Study:
    pending = [a.scene.scene_id for a in ordered_arrangements(participant) if a.state != "submitted"]
    if pending:
        raise Conflict(f"scenes not yet submitted: {', '.join(pending)}")
    if participant.state != "finished":
        participant.state, participant.finished_at = "finished", m.utcnow()
        session.flush()
    return participant.study
