"""Researcher endpoints (API key): studies, scenes, participants, export and import."""

from __future__ import annotations

import mmap
import tempfile
from datetime import datetime
from typing import IO, Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session

from server import crud, datasets, schemas, summaries
from server import models as m
from server.db import writing
from server.deps import ResearcherDep, SessionDep, SettingsDep, StudyResearcherDep
from server.api.predict import inline_schema
from server.schemas import (
    DatasetIn,
    ExportIn,
    ImportOut,
    ParticipantSort,
    ParticipantSummary,
    ResumeLinkOut,
    SceneSummary,
    StudyIn,
    StudyName,
    StudyOut,
    StudyPatch,
)
from sim_scenes.dataset import ParticipantState
from sim_scenes.schema import Scene

router = APIRouter(tags=["researcher"])
# Where the body cap (server/main.py BodySizeLimit) leaves an import's body for the route below.
STAGED_BODY = "tidysim.staged_body"


class StagedBody:
    """A dataset import's body as it arrives: in memory up to `schemas.SHAPE_IN_PROCESS_BYTES`,
    beyond that in a private temporary file (0600, removed when closed), so a 64 MB import is
    not held in the serving process's memory and its shape is checked by a child process that
    reads the file."""

    def __init__(self) -> None:
        self.memory, self.size = bytearray(), 0
        self.file: IO[bytes] | None = None
        self._views: list[mmap.mmap] = []

    def write(self, chunk: bytes) -> None:
        self.size += len(chunk)
        if self.file is None and self.size <= schemas.SHAPE_IN_PROCESS_BYTES:
            self.memory += chunk
            return
        if self.file is None:
            self.file = tempfile.NamedTemporaryFile(prefix="tidysim-import-", suffix=".json")
            self.file.write(self.memory)
            self.memory = bytearray()
        self.file.write(chunk)

    def view(self) -> bytearray | mmap.mmap:
        """The whole body, without copying it (a file is mapped read-only)."""
        if self.file is None:
            return self.memory
        self.file.flush()
        if self.size == 0:
            return bytearray()
        view = mmap.mmap(self.file.fileno(), 0, access=mmap.ACCESS_READ)
        self._views.append(view)
        return view

    def __enter__(self) -> StagedBody:
        return self

    def __exit__(self, *_: object) -> None:
        for view in self._views:
            try:
                view.close()
            except BufferError:  # a slice still referenced: unmapped when collected
                pass
        if self.file is not None:
            self.file.close()


def study_out(session: Session, study: m.Study, count: crud.ParticipantCount | None = None) -> StudyOut:
    count = count or crud.participant_counts(session, [study])[study.id]
    return StudyOut(
        name=study.name,
        title=study.title,
        scenes=[s.scene_id for s in study.scenes],
        consent_text=study.consent_text,
        instructions=study.instructions,
        completion_code=study.completion_code,
        redirect_url=study.redirect_url,
        status=study.status,
        ask_for_computer=study.ask_for_computer,
        created_at=study.created_at,
        participants=count.participants,
        test_runs=count.test_runs,
        consent_version=crud.consent_version_of(session, study),
    )


@router.post("/api/studies", status_code=status.HTTP_201_CREATED)
def create_study(body: StudyIn, session: SessionDep, key: ResearcherDep) -> StudyOut:
    if not key.may(body.name):
        raise crud.Forbidden(f"this key reaches only the studies {', '.join(sorted(key.studies or ()))}")
    with writing(session):
        study = crud.create_study(session, body)
        crud.audit(session, key.name, "create_study", study.name)
    return study_out(session, study)


@router.get("/api/studies")
def list_studies(session: SessionDep, key: ResearcherDep) -> list[StudyOut]:
    """The studies the key reaches, oldest first; `participants` leaves researchers' test runs
    out (they are `test_runs`)."""
    studies = [s for s in crud.list_studies(session) if key.may(s.name)]
    counts = crud.participant_counts(session, studies)
    return [study_out(session, s, counts[s.id]) for s in studies]


@router.get("/api/studies/{study}")
def get_study(study: StudyName, session: SessionDep, key: StudyResearcherDep) -> StudyOut:
    return study_out(session, crud.get_study(session, study))


@router.patch("/api/studies/{study}")
def update_study(study: StudyName, body: StudyPatch, session: SessionDep, key: StudyResearcherDep) -> StudyOut:
    with writing(session):
        row = crud.update_study(session, crud.get_study(session, study), body)
        crud.audit(session, key.name, "update_study", f"{study}: {sorted(body.model_dump(exclude_unset=True))}")
    return study_out(session, row)


@router.get("/api/scenes")
def list_scenes(session: SessionDep, key: ResearcherDep) -> list[SceneSummary]:
    """The catalogue: bundled scenes, the server's scene folders and scenes added to the database."""
    found = crud.catalogue(session)
    return [scene_summary(entry.scene, entry.source) for entry in found.entries.values()]


def scene_summary(scene: Scene, source: str) -> SceneSummary:
    return SceneSummary(
        id=scene.id, version=scene.version, title=scene.title, kind=scene.kind, objects=len(scene.objects), source=source
    )


@router.get("/api/studies/{study}/participants")
def list_participants(
    study: StudyName,
    session: SessionDep,
    key: StudyResearcherDep,
    response: Response,
    q: Annotated[str, Query(max_length=200, description="part of the participant id or external id")] = "",
    state: ParticipantState | None = None,
    offset: Annotated[int, Query(ge=0)] = 0,
    limit: Annotated[int | None, Query(ge=1, le=10_000)] = None,
    sort: Annotated[ParticipantSort | None, Query(description="a column; without it, enrolment order")] = None,
    order: Literal["asc", "desc"] = "asc",
    test_run: Annotated[
        bool | None, Query(description="only test runs (true) or none of them (false); default: everyone")
    ] = None,
) -> list[ParticipantSummary]:
    """Participants with progress, in enrolment order or sorted by a column (missing values last,
    ties in enrolment order); `X-Total-Count` says how many match."""
    total, page = summaries.participant_page(
        session,
        crud.get_study(session, study),
        q.strip(),
        state,
        offset,
        limit,
        sort=sort,
        descending=order == "desc",
        test_run=test_run,
    )
    response.headers["X-Total-Count"] = str(total)
    return page


@router.delete("/api/studies/{study}/participants/{participant_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_participant(study: StudyName, participant_id: str, session: SessionDep, key: StudyResearcherDep) -> Response:
    with writing(session):
        participant = crud.get_participant(session, crud.get_study(session, study), participant_id)
        crud.delete_participant(session, participant)
        crud.audit(session, key.name, "delete_participant", f"{study}/{participant_id}")
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/api/studies/{study}/participants/{participant_id}/resume-link", status_code=status.HTTP_201_CREATED)
def resume_link(
    study: StudyName, participant_id: str, session: SessionDep, key: StudyResearcherDep, settings: SettingsDep, request: Request
) -> ResumeLinkOut:
    """A one-time link (7 days) that resumes this participant in another browser, without a
    second consent: for a participant who asks to continue on a new device."""
    with writing(session):
        participant = crud.get_participant(session, crud.get_study(session, study), participant_id)
        ticket, expires_at = crud.resume_ticket(session, participant)
        crud.audit(session, key.name, "resume_link", f"{study}/{participant_id}")
    base = (settings.public_url or str(request.base_url)).rstrip("/")
    return ResumeLinkOut(participant_id=participant_id, url=resume_url(base, study, ticket), expires_at=expires_at)


def resume_url(base: str, study: str, ticket: str) -> str:
    return f"{base}/study/{study}?resume={ticket}"


TEST_RUN_PARAM = "test_run"  # the study link's query parameter of a test run's ticket (static/study.js)


def test_run_url(base: str, study: str, ticket: str) -> str:
    return f"{base}/study/{study}?{TEST_RUN_PARAM}={ticket}"


EXPORT_ANSWER: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/json": {}, "text/csv": {}}, "description": "the dataset"}
}


@router.get("/api/studies/{study}/export", response_class=Response, responses=EXPORT_ANSWER)
def export(
    study: StudyName,
    session: SessionDep,
    key: StudyResearcherDep,
    format: Literal["json", "csv"] = "json",
    participants: Annotated[
        str | None,
        Query(
            max_length=100_000, description=("only these participants: ids separated by commas (for many, POST the selection)")
        ),
    ] = None,
    state: ParticipantState | None = None,
    include_tests: Annotated[bool, Query(description="also researchers' test runs (left out by default)")] = False,
) -> Response:
    """The study's dataset, or only the participants of `participants` and `state`."""
    selected = [p for p in (part.strip() for part in participants.split(",")) if p] if participants is not None else None
    try:
        selection = ExportIn(format=format, participants=selected, state=state, include_tests=include_tests)
    except ValidationError as exc:
        raise RequestValidationError([{**e, "loc": ("query", *e["loc"])} for e in exc.errors(include_url=False)]) from None
    return exported(session, study, key, selection, "query")


@router.post("/api/studies/{study}/export", response_class=Response, responses=EXPORT_ANSWER)
def export_selection(study: StudyName, body: ExportIn, session: SessionDep, key: StudyResearcherDep) -> Response:
    """The dataset of a selection of participants (ids, a state, or both) in the request body:
    for selections too long for the address of a GET."""
    return exported(session, study, key, body, "body")


def exported(session: Session, study: str, key: crud.Researcher, selection: ExportIn, where: str) -> Response:
    try:
        dataset = datasets.export_study(
            session, study, participants=selection.participants, state=selection.state, include_tests=selection.include_tests
        )
    except crud.InvalidInput as exc:
        raise crud.InvalidInput((where, *exc.loc), exc.msg) from None
    what = study
    if selection.participants is not None or selection.state is not None:
        what = f"{study}: {len(dataset.participants)} selected participants"
    if selection.include_tests:
        what += " (test runs included)"
    with writing(session):
        crud.audit(session, key.name, f"export_{selection.format}", what)
    if selection.format == "csv":
        return Response(datasets.to_csv(dataset), media_type="text/csv")
    return Response(datasets.dump_json(dataset), media_type="application/json")


IMPORT_BODY = {"requestBody": {"required": True, "content": {"application/json": {"schema": inline_schema(DatasetIn)}}}}


@router.post("/api/studies/{study}/import", status_code=status.HTTP_201_CREATED, openapi_extra=IMPORT_BODY)
async def import_dataset(study: StudyName, request: Request, session: SessionDep, key: StudyResearcherDep) -> ImportOut:
    """A dataset (format v1, `DatasetIn`: every list bounded). Stored in short transactions and
    made visible at once when complete (nothing of a failed import is kept). The body is read
    only once the key is known to reach the study, and checked off the event loop: its shape
    first (msgspec, stopping at the first list too long or item of the wrong type; a large body
    in a process of its own), then its records."""
    staged: StagedBody | None = request.scope.get(STAGED_BODY)
    if staged is None:  # the app without its body cap (never served so)
        staged = StagedBody()
        staged.write(await request.body())
    dataset = await run_in_threadpool(parse_dataset, staged, request.headers.get("content-type"))
    return await run_in_threadpool(datasets.import_in_batches, session, dataset, study, key.name)


def parse_dataset(staged: StagedBody, content_type: str | None) -> DatasetIn:
    if content_type is None or content_type.split(";")[0].strip().lower() != "application/json":
        raise RequestValidationError(
            [{"loc": ("body",), "msg": "send the dataset as JSON (Content-Type: application/json)", "type": "content_type"}]
        )
    try:
        if staged.file is not None:
            staged.file.flush()
            shape = schemas.dataset_shape_error_off_process(staged.file.name)
        else:
            shape = schemas.dataset_shape_error(staged.memory)
        raw = staged.view()
        if shape is not None:
            raise schemas.DatasetInvalid([shape])
        return schemas.parse_dataset(raw, shape_checked=True)
    except schemas.DatasetInvalid as exc:
        raise RequestValidationError(exc.errors) from None


class AuditEntry(BaseModel):
    at: datetime
    actor: str  # the researcher key's name, or "cli"
    action: str
    target: str


@router.get("/api/audit")
def audit_log(session: SessionDep, key: ResearcherDep, limit: Annotated[int, Query(ge=1, le=10_000)] = 500) -> list[AuditEntry]:
    """Researcher actions, newest first: who (key name), what, on what, when. Admin keys only."""
    key.require_admin("the audit log")
    return [AuditEntry(at=e.at, actor=e.actor, action=e.action, target=e.target) for e in crud.audit_events(session, limit)]
