"""Database tables (SQLAlchemy 2 typed ORM). Migrations in migrations/ must match this file."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Dialect,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    false,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from sim_scenes.dataset import ArrangementState, ParticipantState, RaterState


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp that is always read back as aware UTC. SQLite stores no zone, so without this
    the same row read "10:00:00+00:00" on PostgreSQL and a naive "10:00:00" on SQLite."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value.astimezone(timezone.utc) if value is not None else None

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSON}


class ApiKey(Base):
    """A researcher key; only its SHA-256 hash is stored."""

    __tablename__ = "api_keys"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None]
    # None: an admin key (every study); else the names of the only studies the key reaches.
    studies: Mapped[list[str] | None] = mapped_column(JSON)
    # When the key last authenticated a request, written at most once a minute (crud.note_key_use); None: never.
    last_used_at: Mapped[datetime | None]


class SceneDefinition(Base):
    """A versioned scene (sim_scenes.schema.Scene as JSON). Arrangements refer to a version. The
    database assigns versions: a new definition under a taken (id, version) gets the next one."""

    __tablename__ = "scenes"
    __table_args__ = (UniqueConstraint("scene_id", "version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    scene_id: Mapped[str] = mapped_column(String(100))
    version: Mapped[int]
    definition: Mapped[dict[str, Any]]
    content_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # Set by `tidysim scenes add`: the latest catalogued version of an id is the catalogue's scene.
    catalogued_at: Mapped[datetime | None]


class Study(Base):
    __tablename__ = "studies"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    title: Mapped[str] = mapped_column(String(200), default="")
    consent_text: Mapped[str] = mapped_column(Text, default="")
    instructions: Mapped[str] = mapped_column(Text, default="")
    completion_code: Mapped[str | None] = mapped_column(String(100))
    redirect_url: Mapped[str | None] = mapped_column(String(500))
    status: Mapped[str] = mapped_column(String(20), default="open")  # open | closed
    # Participants on a phone or tablet are asked to come back on a desktop or laptop computer.
    ask_for_computer: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    scene_links: Mapped[list[StudyScene]] = relationship(
        order_by="StudyScene.position", cascade="all, delete-orphan", lazy="selectin"
    )
    participants: Mapped[list[ParticipantRow]] = relationship(back_populates="study", cascade="all, delete-orphan")
    consent_versions: Mapped[list[ConsentVersionRow]] = relationship(
        order_by="ConsentVersionRow.version", cascade="all, delete-orphan", passive_deletes=True
    )

    @property
    def scenes(self) -> list[SceneDefinition]:
        return [link.scene for link in self.scene_links]


class StudyScene(Base):
    """The ordered scene list of a study, pinned to scene versions."""

    __tablename__ = "study_scenes"
    __table_args__ = (UniqueConstraint("study_id", "position"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    position: Mapped[int]
    scene_pk: Mapped[int] = mapped_column(ForeignKey("scenes.id"))
    scene: Mapped[SceneDefinition] = relationship(lazy="joined")


class ParticipantRow(Base):
    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("study_id", "external_id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    public_id: Mapped[str] = mapped_column(String(40), unique=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    external_id: Mapped[str | None] = mapped_column(String(200))
    prolific_study_id: Mapped[str | None] = mapped_column(String(100))
    prolific_session_id: Mapped[str | None] = mapped_column(String(100))
    state: Mapped[ParticipantState] = mapped_column(String(20), default="started")
    simulated: Mapped[bool] = mapped_column(Boolean, default=False)
    # A researcher's test run ("Try the study"): left out of summaries and exports unless asked for.
    test_run: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    # The study's consent version this participant agreed to (ConsentVersionRow.version); None: not recorded.
    consent_version: Mapped[int | None] = mapped_column(Integer)
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]

    study: Mapped[Study] = relationship(back_populates="participants")
    arrangements: Mapped[list[ArrangementRow]] = relationship(
        back_populates="participant", cascade="all, delete-orphan", passive_deletes=True
    )
    tokens: Mapped[list[ParticipantToken]] = relationship(cascade="all, delete-orphan", passive_deletes=True)


class ConsentVersionRow(Base):
    """Every consent text a study has had, numbered from 1; the newest is the study's consent_text."""

    __tablename__ = "consent_versions"
    __table_args__ = (UniqueConstraint("study_id", "version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    version: Mapped[int]
    text: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ParticipantToken(Base):
    """Access tokens of a participant (a re-enrolment adds one); stored as SHA-256 hashes."""

    __tablename__ = "participant_tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ArrangementRow(Base):
    """One participant's arrangement of one scene. `seq` is the client's sequence number of the
    last applied save (replays with a lower or equal seq are ignored); `revision` counts saves."""

    __tablename__ = "arrangements"
    __table_args__ = (UniqueConstraint("participant_id", "scene_pk"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"), index=True)
    scene_pk: Mapped[int] = mapped_column(ForeignKey("scenes.id"))
    state: Mapped[ArrangementState] = mapped_column(String(20), default="draft")
    seq: Mapped[int] = mapped_column(BigInteger, default=0)  # 64 bits: a bounded step never reaches the end
    revision: Mapped[int] = mapped_column(Integer, default=0)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)

    participant: Mapped[ParticipantRow] = relationship(back_populates="arrangements")
    scene: Mapped[SceneDefinition] = relationship(lazy="joined")
    placements: Mapped[list[PlacementRow]] = relationship(
        order_by="PlacementRow.id", cascade="all, delete-orphan", passive_deletes=True, lazy="selectin"
    )


class PlacementRow(Base):
    __tablename__ = "placements"
    __table_args__ = (UniqueConstraint("arrangement_id", "object_id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    arrangement_id: Mapped[int] = mapped_column(ForeignKey("arrangements.id", ondelete="CASCADE"), index=True)
    object_id: Mapped[str] = mapped_column(String(100))
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float, default=0.0)
    yaw: Mapped[float] = mapped_column(Float, default=0.0)
    placed: Mapped[bool] = mapped_column(Boolean, default=True)


class AuditEvent(Base):
    """Who did what when, for researcher actions."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(100))
    action: Mapped[str] = mapped_column(String(100))
    target: Mapped[str] = mapped_column(String(200), default="")


class ModelVersion(Base):
    """A fitted method (NeatNet or a baseline) saved as a weights-only file; one is active per study."""

    __tablename__ = "model_versions"
    __table_args__ = (UniqueConstraint("study_id", "version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    version: Mapped[int]
    method: Mapped[str] = mapped_column(String(100))
    scenes: Mapped[list[str]] = mapped_column(JSON, default=list)  # scene ids it was fitted on
    checkpoint_path: Mapped[str] = mapped_column(String(1000))
    checkpoint_sha256: Mapped[str] = mapped_column(String(64))
    dataset_hash: Mapped[str] = mapped_column(String(64), default="")
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    active: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ModelFile(Base):
    """A file of a model version, kept in the database so that every host can serve the version
    (`model_registry.load_version`); checked against the version's SHA-256 at every load."""

    __tablename__ = "model_files"
    __table_args__ = (UniqueConstraint("model_version_id", "name"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    model_version_id: Mapped[int] = mapped_column(ForeignKey("model_versions.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    content: Mapped[bytes] = mapped_column(LargeBinary)


class RateCount(Base):
    """Requests per client (a hash of its address) and minute: one limit for every process and
    host (server/ratelimit.py)."""

    __tablename__ = "rate_counts"
    key: Mapped[str] = mapped_column(String(100), primary_key=True)
    minute: Mapped[int] = mapped_column(Integer, primary_key=True)  # minutes since the epoch
    count: Mapped[int] = mapped_column(Integer, default=0)


class ServerHost(Base):
    """A host serving this database (`TIDYSIM_HOST_ID`) and its last heartbeat (server/hosts.py)."""

    __tablename__ = "server_hosts"
    host_id: Mapped[str] = mapped_column(String(200), primary_key=True)
    api_url: Mapped[str] = mapped_column(String(500), default="")
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_seen: Mapped[datetime] = mapped_column(default=utcnow)


class RatingRound(Base):
    """A blinded rating study: test participants rate methods' arrangements of their scenes."""

    __tablename__ = "rating_rounds"
    __table_args__ = (UniqueConstraint("study_id", "name", name="uq_rating_rounds_study_id_name"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))  # unique within its study only
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    model_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id", ondelete="SET NULL"))
    seed: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    raters: Mapped[list[Rater]] = relationship(cascade="all, delete-orphan", passive_deletes=True)


class Rater(Base):
    """A test participant in a rating round, with their own token (stored hashed)."""

    __tablename__ = "raters"
    id: Mapped[int] = mapped_column(primary_key=True)
    public_id: Mapped[str] = mapped_column(String(40), unique=True)
    round_id: Mapped[int] = mapped_column(ForeignKey("rating_rounds.id", ondelete="CASCADE"), index=True)
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    state: Mapped[RaterState] = mapped_column(String(20), default="started")
    finished_at: Mapped[datetime | None]
    items: Mapped[list[RatingItem]] = relationship(
        order_by="RatingItem.position", cascade="all, delete-orphan", passive_deletes=True
    )


class RatingItem(Base):
    """One arrangement to rate. `method` never leaves the server in rater-facing answers."""

    __tablename__ = "rating_items"
    __table_args__ = (UniqueConstraint("rater_id", "position"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    public_id: Mapped[str] = mapped_column(String(40), unique=True)
    rater_id: Mapped[int] = mapped_column(ForeignKey("raters.id", ondelete="CASCADE"), index=True)
    position: Mapped[int]
    experiment: Mapped[str] = mapped_column(String(40))
    scene_pk: Mapped[int] = mapped_column(ForeignKey("scenes.id"))
    method: Mapped[str] = mapped_column(String(100))
    poses: Mapped[dict[str, Any]] = mapped_column(JSON)  # object id -> [x, y, yaw]
    rating: Mapped[float | None] = mapped_column(Float)
    seq: Mapped[int] = mapped_column(Integer, default=0)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    scene: Mapped[SceneDefinition] = relationship(lazy="joined")


class HandoffTicket(Base):
    """A one-time ticket from a landing page to the viser app (server/handoffs.py): the token is
    sealed with a key derived from the ticket, which is not stored (only its hash)."""

    __tablename__ = "handoff_tickets"
    id: Mapped[int] = mapped_column(primary_key=True)
    ticket_hash: Mapped[str] = mapped_column(String(64), unique=True)
    kind: Mapped[str] = mapped_column(String(20))  # participant | rater
    study: Mapped[str] = mapped_column(String(100))
    sealed_token: Mapped[str] = mapped_column(String(200))
    expires_at: Mapped[datetime] = mapped_column(index=True)
