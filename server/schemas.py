"""Request and response bodies of the REST API (pydantic v2)."""

from __future__ import annotations

import functools
import mmap
import multiprocessing
import os
import re
import resource
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from datetime import datetime
import types
from typing import TYPE_CHECKING, Annotated, Any, Literal, Protocol, Union, get_args, get_origin

import msgspec
from pydantic import BaseModel, ConfigDict, Field, HttpUrl, StrictBool, StringConstraints, ValidationError, model_validator
from pydantic.fields import FieldInfo

from sim_scenes.dataset import (
    Arrangement,
    ArrangementState,
    ConsentVersion,
    Dataset,
    Participant,
    ParticipantState,
    Placement,
    StudyInfo,
)
from sim_scenes.schema import SLUG, Scene

if TYPE_CHECKING:
    from typing_extensions import Buffer

StudyName = Annotated[str, Field(pattern=SLUG, max_length=100)]
SceneId = Annotated[str, Field(pattern=SLUG, max_length=100)]
# A bound, not a study design limit: 1000 ids fit the request body cap with room to spare.
MAX_STUDY_SCENES = 1000


# A body with more fields than its schema knows is one error, not one per field: pydantic makes
# and FastAPI renders an error for each (22,000 unknown keys took 0.3 s a request).
MAX_UNKNOWN_FIELDS = 10


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _few_unknown_fields(cls, data: Any) -> Any:
        unknown = _unknown_fields(cls, data, inner=False)
        if len(unknown) > MAX_UNKNOWN_FIELDS:
            raise ValueError(f"{len(unknown)} fields not in the schema, e.g. {', '.join(repr(k[:40]) for k in unknown[:3])}")
        return data


def _unknown_fields(model: type[BaseModel], data: Any, inner: bool = True) -> list[str]:
    """Keys of `data` (and of its records validated by models without this check) that `model`
    does not know; counted in full only where a record has more keys than its model has fields."""
    if not isinstance(data, dict) or (inner and issubclass(model, _In)):
        return []
    fields = model.model_fields
    unknown = [str(k) for k in data if k not in fields] if len(data) > len(fields) else []
    for name, record in _records_of(model).items():
        value = data.get(name)
        for item in (value if isinstance(value, list) else [value])[:MAX_OBJECTS]:
            if isinstance(item, dict) and len(item) > len(record.model_fields):
                unknown += _unknown_fields(record, item)
    return unknown


@functools.cache
def _records_of(model: type[BaseModel]) -> dict[str, type[BaseModel]]:
    """The fields of `model` that hold records (a model, or a list of them)."""
    found = {}
    for name, field in model.model_fields.items():
        pending = [field.annotation]
        while pending:
            annotation = pending.pop()
            if isinstance(annotation, type) and issubclass(annotation, BaseModel):
                found[name] = annotation
            else:
                pending += [a for a in get_args(annotation) if not isinstance(a, FieldInfo)]
    return found


# --- participants ----------------------------------------------------------------------------


ProlificId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,100}$")]


# An external id (e.g. a Prolific PID) is trimmed of surrounding white space, then compared
# exactly: "P01" and "p01" are two participants (Prolific's ids are case-sensitive).
ExternalId = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=200)]


class EnrolIn(_In):
    external_id: ExternalId | None = Field(
        None, description="e.g. a Prolific PID, trimmed, case-sensitive; an id already enrolled needs `resume_token` (else 409)"
    )
    consent: Literal[True] = Field(description="must be true: nobody is enrolled without consent")
    resume_token: Annotated[str, Field(min_length=1, max_length=100)] | None = Field(
        None, description="a token this browser holds for the participant of `external_id`: enrols it again"
    )
    prolific_study_id: ProlificId | None = Field(None, description="Prolific's STUDY_ID from the link; exported")
    prolific_session_id: ProlificId | None = Field(None, description="Prolific's SESSION_ID from the link; exported")
    simulated: bool = Field(False, strict=True, description="generated participants: needs a researcher key of the study (403)")
    consent_version: Annotated[int, Field(ge=1, le=2**31 - 1, strict=True)] | None = Field(
        None, description="the consent version the participant read; if the text has changed since: 409 (read it again)"
    )
    test_run_ticket: Annotated[str, Field(min_length=1, max_length=100)] | None = Field(
        None,
        description="a researcher's test-run link's ticket (Try the study): enrols that test run, open study or not; one use",
    )


class EnrolOut(BaseModel):
    participant_id: str
    token: str = Field(description="bearer token for the participant endpoints; shown once")
    study: str


class HandoffIn(_In):
    kind: Literal["participant", "rater", "resume"] = Field(
        description="a ticket redeems only as its kind: 'resume' for a researcher-issued resume link"
    )
    ticket: Annotated[str, Field(min_length=1, max_length=100)] = Field(description="from the 3D app's link; single use")


class HandoffOut(BaseModel):
    study: str = Field(description="empty for a rater")
    token: str = Field(description="the participant or rater token the ticket was issued for")


MAX_SEQ = 2**53 - 1  # the largest integer every JSON client reads exactly


class SaveIn(_In):
    seq: Annotated[
        int,
        Field(
            ge=1,
            le=MAX_SEQ,
            strict=True,
            description=(
                "client sequence number, increasing per scene: above the stored one (else a replay) and at most "
                "1000 above it (else 409)"
            ),
        ),
    ]
    placements: Annotated[list[Placement], Field(max_length=64)]


class SaveOut(BaseModel):
    seq: int
    revision: int
    applied: bool = Field(description="false: a replay or out-of-order save, nothing changed")
    state: ArrangementState


class ArrangementOut(BaseModel):
    scene: str
    scene_version: int
    state: ArrangementState
    seq: int
    revision: int
    placements: list[Placement]


class SceneProgress(BaseModel):
    scene: str
    title: str
    state: Literal["todo", ArrangementState]
    revision: int


class ParticipantMe(BaseModel):
    participant_id: str
    study: str
    study_title: str
    instructions: str
    state: str
    scenes: list[SceneProgress]
    next_scene: str | None
    test_run: bool = Field(
        False, description="a researcher's test run (Try the study): it goes on in a study closed to participants"
    )


class SceneWithDraft(BaseModel):
    scene: dict[str, Any] | None = Field(description="scene definition (sim_scenes schema); null when all done")
    position: int | None = Field(None, description="0-based index of the scene in the study")
    total: int
    arrangement: ArrangementOut | None


class FinishOut(BaseModel):
    completion_code: str | None
    redirect_url: str | None


# --- researchers -----------------------------------------------------------------------------


ASK_FOR_COMPUTER = (
    "participants on a phone or tablet are asked, before the consent, to come back on a desktop or laptop computer with a mouse"
)


class StudyIn(_In):
    name: StudyName
    title: Annotated[str, Field(max_length=200)] = ""
    scenes: Annotated[list[SceneId], Field(min_length=1, max_length=MAX_STUDY_SCENES)]
    consent_text: Annotated[str, Field(max_length=20000)] = ""
    instructions: Annotated[str, Field(max_length=20000)] = ""
    completion_code: Annotated[str, Field(max_length=100)] | None = None
    redirect_url: HttpUrl | None = None
    status: Literal["open", "closed"] = "open"
    ask_for_computer: StrictBool = Field(False, description=ASK_FOR_COMPUTER)


class StudyPatch(_In):
    """Only the fields sent change. Fields the study cannot be without take no null (a 422, not a
    half-cleared study); completion code and redirect URL may be cleared with null."""

    # A default of None means "not sent" while the type refuses a null sent: pydantic allows
    # that (defaults are not validated), mypy's assignment check does not, hence the markers.
    title: Annotated[str, Field(max_length=200)] = None  # type: ignore[assignment]
    scenes: Annotated[list[SceneId], Field(min_length=1, max_length=MAX_STUDY_SCENES)] = None  # type: ignore[assignment]
    consent_text: Annotated[str, Field(max_length=20000)] = None  # type: ignore[assignment]
    instructions: Annotated[str, Field(max_length=20000)] = None  # type: ignore[assignment]
    completion_code: Annotated[str, Field(max_length=100)] | None = None
    redirect_url: HttpUrl | None = None
    status: Literal["open", "closed"] = None  # type: ignore[assignment]
    ask_for_computer: StrictBool = Field(None, description=ASK_FOR_COMPUTER)  # type: ignore[assignment]


class StudyOut(BaseModel):
    name: str
    title: str
    scenes: list[str]
    consent_text: str
    instructions: str
    completion_code: str | None
    redirect_url: str | None
    status: str
    ask_for_computer: bool = Field(description=ASK_FOR_COMPUTER)
    created_at: datetime
    participants: int = Field(description="participants who enrolled, researchers' test runs left out")
    test_runs: int = Field(0, description="researchers' test runs (Try the study), counted apart from participants")
    consent_version: int = Field(0, description="the version of consent_text: each change of the text is a new one")


class ConsentVersionOut(BaseModel):
    version: int
    text: str
    created_at: datetime
    participants: int = Field(description="participants (test runs left out) who agreed to this version")


KeyName = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=100)]


class KeyIn(_In):
    name: KeyName = Field(description="who or what the key is for (shown in the audit log)")
    studies: Annotated[list[StudyName], Field(min_length=1, max_length=MAX_STUDY_SCENES)] | None = Field(
        None, description="the only studies the key reaches (they need not exist yet); null: an admin key, every study"
    )


class KeyScopeIn(_In):
    studies: Annotated[list[StudyName], Field(min_length=1, max_length=MAX_STUDY_SCENES)] | None = Field(
        description="the only studies the key reaches from now on; null: every study (an admin key)"
    )


class KeyOut(BaseModel):
    id: int
    name: str
    studies: list[str] | None = Field(description="the only studies the key reaches; null: an admin key")
    created_at: datetime
    revoked_at: datetime | None
    last_used_at: datetime | None = Field(
        None, description="when the key last authenticated a request, to the minute (written at most once a minute); null: never"
    )
    current: bool = Field(False, description="the key this request was made with")


class KeyCreated(KeyOut):
    key: str = Field(description="the key itself: shown only in this answer (only its hash is stored)")


class SceneSummary(BaseModel):
    id: str
    version: int
    title: str
    kind: str
    objects: int
    source: str = Field(description="'bundled', the scene folder it is read from, or 'database vN' (`tidysim scenes add`)")


class ParticipantSummary(BaseModel):
    participant_id: str
    external_id: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    state: str
    simulated: bool
    started_at: datetime
    finished_at: datetime | None
    last_saved_at: datetime | None = Field(None, description="the participant's latest save of any scene")
    scenes_submitted: int
    scenes_total: int
    test_run: bool = Field(False, description="a researcher's test run (Try the study), left out of summaries and exports")
    consent_version: int | None = Field(None, description="the study's consent version they agreed to; null: not recorded")


# What the participant list sorts by (server/summaries.py: each an ORDER BY of its query).
ParticipantSort = Literal[
    "participant_id", "external_id", "state", "started_at", "finished_at", "last_saved_at", "scenes_submitted", "time_taken"
]
# Participant ids of an export's selection: at most as many as a study of an import may have.
MAX_SELECTED = 20_000
SelectedIds = Annotated[list[Annotated[str, Field(min_length=1, max_length=40)]], Field(min_length=1, max_length=MAX_SELECTED)]


class ExportIn(_In):
    """Which participants an export holds: `participants` (their ids), those in `state`, or both;
    researchers' test runs only with `include_tests`."""

    format: Literal["json", "csv"] = "json"
    participants: SelectedIds | None = Field(None, description="only these participants (ids as in the export); unknown ids: 422")
    state: ParticipantState | None = Field(None, description="only participants in this state")
    include_tests: bool = Field(False, strict=True, description="also researchers' test runs (left out by default)")


class TestRunOut(BaseModel):
    participant_id: str = Field(
        description="the test run's id once its consent is agreed to (then marked in the participant list)"
    )
    url: str = Field(description="opens the study at its consent as this test run; one enrolment, open or closed study")
    expires_at: datetime


class ResumeLinkOut(BaseModel):
    participant_id: str
    url: str = Field(description="the study link with a one-time resume ticket; send it to the participant")
    expires_at: datetime


# An import's bounds: every list of a dataset has a maximum length, so a body's shape, not only
# its bytes, bounds what validating it costs. 20,000 participants of ordinary studies fill the
# largest import body (64 MB) several times over.
MAX_IMPORT_PARTICIPANTS = 20_000
MAX_OBJECTS = 64  # per scene (sim_scenes.schema.Scene), so placements per arrangement too
MAX_CONSENT_VERSIONS = 1000  # a study's consent texts in an imported dataset


class ArrangementIn(Arrangement):
    placements: Annotated[list[Placement], Field(max_length=MAX_OBJECTS)]


class ParticipantIn(Participant):
    external_id: ExternalId | None = Field(None, description="e.g. a Prolific PID (trimmed, case-sensitive)")
    # The bounded records: lists are invariant, so to mypy a list of them does not override the
    # base's list of records (one could append a plain Arrangement through a Participant).
    arrangements: Annotated[list[ArrangementIn], Field(max_length=MAX_STUDY_SCENES)]  # type: ignore[assignment]


class StudyInfoIn(StudyInfo):
    scenes: Annotated[list[str], Field(max_length=MAX_STUDY_SCENES, description="scene ids in the order participants see them")]
    consent_versions: Annotated[list[ConsentVersion], Field(max_length=MAX_CONSENT_VERSIONS)] = Field(default_factory=list)


class DatasetIn(Dataset):
    """A dataset (sim_scenes.dataset, format v1) as `POST .../import` takes it: the same records
    with every list bounded."""

    study: StudyInfoIn
    scenes: Annotated[list[Scene], Field(max_length=MAX_STUDY_SCENES)]
    participants: Annotated[list[ParticipantIn], Field(max_length=MAX_IMPORT_PARTICIPANTS)]  # type: ignore[assignment]  # as in ParticipantIn


# The same records as a shape msgspec checks while it parses, before pydantic sees the body:
# every object with its known keys only, every list bounded, every leaf a scalar (its type and
# range are left to pydantic, which also says what a field must be). msgspec stops at the first
# break without building the rest; pydantic-core parses the whole body first (60 MB of
# `[0, 0, ...]` took 1.8 GB and 4 s before the first error). A list of records is first read as
# raw slices of the body (no objects built), its length checked, then each record in turn: no
# single step of the check builds much or holds the interpreter long.
_Scalar = str | int | float | bool | None


def _head_field(name: str, kind: Any, required: bool) -> tuple[str, Any] | tuple[str, Any, Any]:
    """A head's field for msgspec.defstruct: (name, type), or (name, type, UNSET) if optional."""
    return (name, kind) if required else (name, kind, msgspec.UNSET)


class _Decodes(Protocol):
    """What a field's shape is decoded by: a msgspec Decoder, or _ListOfRecords."""

    def decode(self, raw: msgspec.Raw, /) -> Any: ...


class _Shape:
    """The shape of one pydantic model: a msgspec "head" of its record (every field a raw slice of
    the body, required ones required, no others allowed), then each field decoded as its own
    shape. A list of records decodes to heads only (nested lists stay unread slices), so an item
    of the wrong kind stops it at once, and a list too long is refused before its items are."""

    def __init__(self, model: type[BaseModel]) -> None:
        self.fields: dict[str, tuple[_Decodes, _Shape | None, bool]] = {}  # decoder, record shape, a list?
        for name, field in model.model_fields.items():
            self.fields[name] = self._field(field.annotation, tuple(field.metadata))
        # A record of scalars only (a placement) is its own head: one object per item, not one a field.
        leaf = all(record is None and not many for _, record, many in self.fields.values())
        head = [
            # (a leaf's decoders are msgspec's own: _ListOfRecords decodes lists only)
            _head_field(
                name, decoder.type if leaf and isinstance(decoder, msgspec.json.Decoder) else msgspec.Raw, field.is_required()
            )
            for (name, (decoder, _, _)), field in zip(self.fields.items(), model.model_fields.values(), strict=True)
        ]
        if leaf:
            self.fields = {}
        self.head = msgspec.defstruct(f"{model.__name__}Head", head, forbid_unknown_fields=True, gc=False, kw_only=True)
        # A head's fields are known only at runtime: its attributes are read by name.
        self.decoder: msgspec.json.Decoder[Any] = msgspec.json.Decoder(self.head)
        # What a list of these records is first read as, to check its length: the required fields
        # only (other keys skipped unread), so an item costs one small object, and an item that
        # is not an object or lacks a required field stops the list at once.
        self.minimal = msgspec.defstruct(f"{model.__name__}Minimal", [f for f in head if len(f) == 2], gc=False, kw_only=True)

    @staticmethod
    def _field(annotation: Any, metadata: tuple) -> tuple[_Decodes, _Shape | None, bool]:
        origin, args = get_origin(annotation), get_args(annotation)
        nullable = origin in (Union, types.UnionType) and type(None) in args
        rest = [a for a in args if a is not type(None)] if nullable else []
        if len(rest) == 1:
            annotation, (origin, args) = rest[0], (get_origin(rest[0]), get_args(rest[0]))
        while origin is Annotated:
            metadata, annotation = metadata + tuple(args[1:]), args[0]
            origin, args = get_origin(annotation), get_args(annotation)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            model = _Shape(annotation)
            return msgspec.json.Decoder(model.head | None if nullable else model.head), model, False
        if origin is list:
            longest = min((m.max_length for m in _flat(metadata) if getattr(m, "max_length", None) is not None), default=None)
            item = args[0]
            while get_origin(item) is Annotated:
                item = get_args(item)[0]
            record = _Shape(item) if isinstance(item, type) and issubclass(item, BaseModel) else None
            if record is not None and longest is not None:
                return _ListOfRecords(record, longest, nullable), record, True
            shape: Any = types.GenericAlias(list, record.head if record else _scalar(item))  # list[...] of a runtime type
            if longest is not None:
                shape = Annotated[shape, msgspec.Meta(max_length=longest)]
            return msgspec.json.Decoder(shape | None if nullable else shape), record, True
        return msgspec.json.Decoder(_scalar(annotation) | None if nullable else _scalar(annotation)), None, False

    def check(self, body: Buffer, loc: list[str | int]) -> dict[str, Any] | None:
        try:
            return self.check_head(self.decoder.decode(body), loc)
        except msgspec.DecodeError as exc:
            return _shape_error(exc, loc)

    def check_head(self, head: Any, loc: list[str | int]) -> dict[str, Any] | None:
        for name, (decoder, record, many) in self.fields.items():
            raw = getattr(head, name)
            if raw is msgspec.UNSET:
                continue
            where = [*loc, name]
            try:
                value = decoder.decode(raw)
            except RecursionError:
                return {"loc": where, "msg": "JSON nested too deeply", "type": "json_invalid"}
            except msgspec.DecodeError as exc:
                return _shape_error(exc, where)
            if record is None or value is None:
                continue
            for i, item in enumerate(value) if many else [(None, value)]:
                error = record.check_head(item, where if i is None else [*where, i])
                if error is not None:
                    return error
        return None


class _ListOfRecords:
    """A bounded list of records, read twice: as minimal items to check its length (cheap however
    long it is), then, within its bound, as the records' heads."""

    def __init__(self, record: _Shape, longest: int, nullable: bool) -> None:
        # list[...] of the records' runtime types
        bounded: Any = Annotated[types.GenericAlias(list, record.minimal), msgspec.Meta(max_length=longest)]
        heads = types.GenericAlias(list, record.head)
        self.length = msgspec.json.Decoder(bounded | None if nullable else bounded)
        self.items = msgspec.json.Decoder(heads | None if nullable else heads)

    def decode(self, raw: msgspec.Raw) -> list[Any] | None:
        self.length.decode(raw)
        return self.items.decode(raw)


def _scalar(annotation: Any) -> Any:
    origin = get_origin(annotation)
    if origin is tuple:
        return Annotated[list[_Scalar], msgspec.Meta(max_length=len(get_args(annotation)))]
    if origin in (Union, types.UnionType) and any(get_origin(a) is tuple for a in get_args(annotation)):
        return Annotated[list[_Scalar], msgspec.Meta(max_length=max(len(get_args(a)) for a in get_args(annotation)))] | None
    if (
        origin in (list, dict)
        or annotation in (dict, list, Any)
        or (isinstance(annotation, type) and issubclass(annotation, BaseModel))
    ):
        raise TypeError(f"no shape for {annotation!r}: bound it in the schema")
    return _Scalar  # str, numbers, bool, datetime, Literal: pydantic checks which


def _flat(metadata: tuple) -> list[Any]:
    return [inner for m in metadata for inner in ([m, *m.metadata] if isinstance(m, FieldInfo) else [m])]


_AT = re.compile(r" - at `\$(.*)`$")


def _shape_error(exc: msgspec.DecodeError, loc: list[str | int]) -> dict[str, Any]:
    text = str(exc)
    where = _AT.search(text)
    if where:
        loc = [
            *loc,
            *(
                int(part) if part.isdigit() else part
                for pair in re.findall(r"\.(\w+)|\[(\d+)\]", where[1])
                for part in pair
                if part
            ),
        ]
        text = text[: where.start()]
    text = text.replace("`bool | int | float | str | null`", "a single value (a number, string, boolean or null)")
    return {"loc": loc, "msg": text, "type": "value_error" if isinstance(exc, msgspec.ValidationError) else "json_invalid"}


_DATASET_SHAPE = _Shape(DatasetIn)


# Import bodies over this size are staged in a file (server/api/research.py StagedBody) and their
# shape is checked in a process of its own: msgspec holds the interpreter for the whole parse of
# one list (0.7 s for 2 million tiny participants on this machine), and the serving process must
# go on answering meanwhile.
SHAPE_IN_PROCESS_BYTES = 1024 * 1024
_checker: ProcessPoolExecutor | None = None
_checker_lock = threading.Lock()


# The checker's heap is capped (RLIMIT_DATA): a body of millions of tiny items (["a", "a", ...]
# as a list of scene ids) is built before its length is known, and is refused when it does not fit.
SHAPE_CHECKER_HEAP_BYTES = 384 * 1024 * 1024
TOO_MANY_ITEMS = {"loc": ["body"], "msg": "the dataset has far more items than an import may have", "type": "value_error"}


def _start_checker(parent: int) -> None:
    resource.setrlimit(resource.RLIMIT_DATA, (SHAPE_CHECKER_HEAP_BYTES, SHAPE_CHECKER_HEAP_BYTES))

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def dataset_shape_error_off_process(path: str) -> dict[str, Any] | None:
    """`dataset_shape_error` of the body in file `path`, in a spawned child process (started by
    the first large import and kept; it ends with its parent); here if the child died."""
    global _checker
    with _checker_lock:
        if _checker is None:
            spawn = multiprocessing.get_context("spawn")  # forking a threaded server is unsafe
            _checker = ProcessPoolExecutor(max_workers=1, mp_context=spawn, initializer=_start_checker, initargs=(os.getpid(),))
        checker = _checker
    try:
        return checker.submit(dataset_shape_error_of_file, path).result()
    except BrokenProcessPool:
        with _checker_lock:
            if _checker is checker:
                _checker = None
        return dataset_shape_error_of_file(path)


def dataset_shape_error_of_file(path: str) -> dict[str, Any] | None:
    with open(path, "rb") as file:
        if os.fstat(file.fileno()).st_size == 0:
            return dataset_shape_error(b"")
        with mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as view:
            try:
                return dataset_shape_error(view)
            except MemoryError:
                return TOO_MANY_ITEMS


def parse_dataset(body: Buffer, shape_checked: bool = False) -> DatasetIn:
    """An import's body checked in steps that each hold the interpreter briefly: its shape (unless
    `shape_checked`), then each participant's records, then the rest and their consistency.
    Raises DatasetInvalid with every error found (the 422 shows the first few and the count)."""
    shape = None if shape_checked else dataset_shape_error(body)
    if shape is not None:
        raise DatasetInvalid([shape])
    head = _DATASET_SHAPE.decoder.decode(body)
    errors: list[dict[str, Any]] = []
    participants = []
    for i, raw in enumerate(msgspec.json.decode(head.participants, type=list[msgspec.Raw])):
        try:
            participants.append(ParticipantIn.model_validate_json(bytes(raw)))
        except ValidationError as exc:
            errors += _located(exc, ("body", "participants", i))
    rest = {
        name: msgspec.json.decode(getattr(head, name))
        for name in DatasetIn.model_fields
        if name != "participants" and getattr(head, name) is not msgspec.UNSET
    }
    try:  # with participants refused, the rest alone (their consistency cannot be judged)
        dataset = DatasetIn.model_validate({**rest, "participants": [] if errors else participants})
    except ValidationError as exc:
        errors += _located(exc, ("body",))
    if errors:
        raise DatasetInvalid(errors)
    return dataset


class DatasetInvalid(ValueError):
    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__(f"{len(errors)} errors")
        self.errors = errors


def _located(exc: ValidationError, prefix: tuple) -> list[dict[str, Any]]:
    return [{**e, "loc": (*prefix, *e["loc"])} for e in exc.errors(include_url=False, include_input=False)]


def dataset_shape_error(body: Buffer) -> dict[str, Any] | None:
    """The first way `body` breaks the shape of an import (not JSON, a list too long, an item of
    the wrong type, an unknown field), as a 422 error item; None if its shape is fine."""
    try:
        return _DATASET_SHAPE.check(body, ["body"])
    except RecursionError:
        return {"loc": ["body"], "msg": "JSON nested too deeply", "type": "json_invalid"}


class ImportOut(BaseModel):
    study: str
    participants: int
    arrangements: int
    notes: list[str] = Field(default_factory=list, description="e.g. a scene stored under a version the database assigned")


# --- the researcher dashboard's summaries (server/summaries.py) -------------------------------


class SceneStats(BaseModel):
    scene: str
    title: str
    position: int = Field(description="0-based place in the study's scene list")
    submitted: int
    drafts: int = Field(description="arrangements saved but not submitted")
    median_seconds: float | None = Field(
        description="median time from the previous submission (or enrolling) to submitting this scene"
    )
    stopped_here: int = Field(description="unfinished participants whose first scene not yet submitted is this one")
    dropped_here: int = Field(description="of those, the ones idle for idle_minutes or abandoned: drop-outs at this scene")


class EnrolmentBucket(BaseModel):
    at: datetime = Field(description="start of the bucket")
    bucket_seconds: int
    enrolled: int
    finished: int
    total_enrolled: int
    total_finished: int


class StudySummary(BaseModel):
    study: str
    status: str
    enrolled: int
    consented: int = Field(description="equals enrolled: enrolment needs consent, and declining stores nothing")
    finished: int
    by_state: dict[str, int]
    simulated: int
    test_runs: int = Field(0, description="researchers' test runs of the study, counted in the figures only with include_tests")
    tests_included: bool = Field(False, description="whether the figures count the test runs")
    idle_minutes: int
    scenes: list[SceneStats]
    enrolment: list[EnrolmentBucket] = Field(description="enrolments and finishes over time, oldest first")


class ArrangementDetail(BaseModel):
    scene: str
    scene_version: int
    state: ArrangementState
    revision: int
    updated_at: datetime
    placements: list[Placement]


class ParticipantArrangements(BaseModel):
    participant: ParticipantSummary
    arrangements: list[ArrangementDetail] = Field(description="in the study's scene order")


class ObjectOverlay(BaseModel):
    object: str
    name: str
    participants: list[str] = Field(description="participant id of each point")
    x: list[float]
    y: list[float]
    yaw: list[float]
    mean: tuple[float, float, float] | None = Field(description="mean x, y and circular mean yaw; null when nobody placed it")
    ideal_participants: list[str]
    ideal_x: list[float]
    ideal_y: list[float]
    ideal_mean: tuple[float, float, float] | None


class SceneOverlay(BaseModel):
    study: str
    scene: dict[str, Any] = Field(description="the scene definition (sim_scenes schema) of the study's version")
    participants: int = Field(description="participants with an arrangement shown")
    objects: list[ObjectOverlay]
    has_ideals: bool = Field(description="the study has a truth sidecar with ideals of these participants")


class PreviewIn(_In):
    scene: SceneId


class PreviewOut(BaseModel):
    url: str = Field(description="a one-time link (10 minutes) to the read-only 3D view")


class PreviewTicketIn(_In):
    ticket: Annotated[str, Field(min_length=1, max_length=100)]


class PreviewArrangement(BaseModel):
    study: str
    participant_id: str
    scene: dict[str, Any] = Field(description="the scene definition (sim_scenes schema) of the study's version")
    arrangement: ArrangementDetail


# --- predictions ----------------------------------------------------------------------------

Size = tuple[
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
]
MAX_TARGET_OBJECTS = 40
Coordinate = Annotated[float, Field(ge=-5, le=5, allow_inf_nan=False)]
SurfaceSize = tuple[Annotated[float, Field(gt=0, le=10)], Annotated[float, Field(gt=0, le=10)]]


class ObjectIn(_In):
    """An object by name; with x and y it is observed where it belongs (inline scenes)."""

    name: Annotated[str, Field(min_length=1, max_length=100, description="e.g. 'coffee mug', \"rubik's cube\"; any words")]
    size: Size | None = Field(None, description="footprint x, y and height in metres (default 0.1 each)")
    x: Coordinate | None = Field(None, description="observed position, metres from the surface centre (with y)")
    y: Coordinate | None = None
    yaw: Annotated[float, Field(allow_inf_nan=False)] = Field(0.0, description="observed yaw, radians")

    @model_validator(mode="after")
    def _whole_position(self) -> ObjectIn:
        if (self.x is None) != (self.y is None):
            raise ValueError("give an observed object both x and y (or neither)")
        return self

    @property
    def observed(self) -> bool:
        return self.x is not None


class ExampleIn(_In):
    """One example arrangement: a stored scene (`scene` + `placements`) or an inline one, e.g. a
    table a robot saw (`objects`, each with x and y, + `surface`)."""

    scene: SceneId | None = Field(None, description="a scene of the study or of the catalogue")
    placements: Annotated[list[Placement], Field(min_length=1, max_length=64)] | None = None
    objects: Annotated[list[ObjectIn], Field(min_length=1, max_length=64)] | None = Field(
        None, description="inline scene: the objects by name, each where the user keeps it"
    )
    surface: SurfaceSize | None = Field(None, description="inline scene: width, depth (m), default 1.2 x 0.8")

    @model_validator(mode="after")
    def _one_kind(self) -> ExampleIn:
        if self.scene is not None:
            if self.placements is None or self.objects is not None or self.surface is not None:
                raise ValueError("a stored scene's example gives scene and placements (no objects or surface)")
        elif self.objects is None or self.placements is not None:
            raise ValueError("give scene + placements, or objects (+ surface) for an inline scene")
        elif not all(o.observed for o in self.objects):
            raise ValueError("every object of an inline example needs x and y")
        return self


class TargetIn(_In):
    scene: SceneId | None = Field(None, description="a catalogue scene: place its objects")
    placements: Annotated[list[Placement], Field(min_length=1, max_length=64)] | None = Field(
        None, description="with `scene`: objects observed where they belong; the others are predicted"
    )
    objects: Annotated[list[ObjectIn], Field(min_length=1, max_length=MAX_TARGET_OBJECTS)] | None = Field(
        None, description="an inline scene: objects by name; those with x and y are observed, the others predicted"
    )
    surface: SurfaceSize | None = Field(
        None, description="width, depth (m) of the surface for an object list (default 1.2 x 0.8)"
    )


class PredictIn(_In):
    study: StudyName = Field(description="whose models to use")
    method: Annotated[str, Field(max_length=100)] | None = Field(None, description="default: the study's active model")
    k: Annotated[int, Field(ge=1, le=64)] | None = Field(None, description="neighbours of the kNN methods (default: as fitted)")
    participant_id: Annotated[str, Field(max_length=40)] | None = Field(
        None, description="use this participant's submitted arrangements as the examples"
    )
    examples: Annotated[list[ExampleIn], Field(max_length=10)] | None = Field(
        None, description="the user's example arrangements, e.g. observed by a robot"
    )
    target: TargetIn


class PosedObject(BaseModel):
    object: str
    name: str
    x: float
    y: float
    yaw: float


class ApproximatedName(BaseModel):
    name: str
    unknown: list[str] = Field(description="its words without a vector")
    used: list[str] = Field(description="the vocabulary words that stand for it")
    fallback: Literal["other words", "subword"]


class PredictOut(BaseModel):
    study: str
    method: str
    model_version: int
    poses: list[PosedObject] = Field(description="one per predicted object (observed ones are not repeated)")
    approximated: list[ApproximatedName] = Field(description="names embedded by a fallback for unknown words")


class ModelVersionOut(BaseModel):
    version: int
    method: str
    scenes: list[str]
    active: bool
    dataset_hash: str
    metrics: dict[str, Any]
    created_at: datetime


class UserPoint(BaseModel):
    participant_id: str
    external_id: str | None
    trained: bool = Field(description="among the version's training participants (else held out or enrolled later)")
    x: float
    y: float
    labels: dict[str, str] = Field(description="the truth sidecar's labels of this participant (values as text)")


class UserSpaceOut(BaseModel):
    study: str
    model_version: int
    latent_dim: int
    axes: tuple[str, str] = Field(description="what x and y are: u[0], u[1], or the first two principal axes of u")
    labels: list[str] = Field(
        description="truth sidecar labels that vary among the participants, those shaping the model's scenes first"
    )
    points: list[UserPoint] = Field(description="one per participant with a submitted arrangement of the model's scenes")


# --- rating study ---------------------------------------------------------------------------

RATED_EXPERIMENTS = ("known-scene", "unseen-object", "new-scene")


class RatingRoundIn(_In):
    name: StudyName = Field(description="a name for the round, unique")
    model_version: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = Field(
        None, description="a NeatNet version of the study (default: the active one)"
    )
    participants: Annotated[list[Annotated[str, Field(max_length=40)]], Field(min_length=1, max_length=200)] | None = Field(
        None, description="test participants who will rate (default: the model's held-out test participants)"
    )
    experiments: Annotated[list[Literal["known-scene", "unseen-object", "new-scene"]], Field(max_length=3)] | None = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0


class RaterOut(BaseModel):
    rater_id: str
    participant_id: str
    token: str = Field(description="the rater's bearer token; shown once")
    items: int
    url: str | None = Field(None, description="the rater's link, <public_url>/rate#<token> (the token in the fragment)")


class RatingRoundOut(BaseModel):
    name: str
    study: str
    model_version: int
    raters: list[RaterOut]


class RaterProgress(BaseModel):
    rater_id: str
    participant_id: str | None
    state: str
    items: int
    rated: int
    finished_at: datetime | None


class RatingRoundSummary(BaseModel):
    name: str
    study: str
    model_version: int | None = Field(description="null once that version was deleted")
    seed: int
    created_at: datetime
    raters: list[RaterProgress]


class RatingItemOut(BaseModel):
    """What a rater sees: an arrangement to rate. Never the method that made it."""

    item_id: str
    position: int
    scene: dict[str, Any]
    placements: list[Placement]
    rating: float | None
    seq: int = Field(0, description="seq of the stored rating: the next PUT must send a higher one")


class RaterItems(BaseModel):
    round: str
    state: str
    question: str
    items: list[RatingItemOut]


class RatingIn(_In):
    # strict: `true` is not a rating of 1, nor "7" a seq of 7
    seq: Annotated[int, Field(ge=1, le=2**31 - 1, strict=True)]
    rating: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False, strict=True, description="0 untidy ... 10 perfectly tidy")]


class RatingOut(BaseModel):
    item_id: str
    seq: int
    rating: float | None
    applied: bool


class RatingCell(BaseModel):
    experiment: str
    scene: str
    method: str
    n: int
    mean: float | None
    sd: float | None


class RatingResults(BaseModel):
    round: str
    raters: int
    raters_finished: int
    cells: list[RatingCell]
    neatnet_above_pose_graph: float | None = Field(
        description="share of raters whose mean NeatNet rating beats their mean Pose-Graph rating (known scenes)"
    )
