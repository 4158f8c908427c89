"""The researcher dashboard: its page (/dashboard, static/dashboard/), the vendored front-end
libraries (/static/vendor/) and the read-only summaries it shows (server/summaries.py). The page
holds no data: it signs in with a researcher key kept in the tab's sessionStorage and reads
everything through the REST API."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, RedirectResponse

from server import crud, handoffs, summaries
from server.api.research import test_run_url
from server.config import STATIC_DIR
from server.db import writing
from server.deps import SessionDep, SettingsDep, StudyResearcherDep
from server.links import PREVIEW_PARAM, ui_base_url, viser_link
from server.schemas import (
    ConsentVersionOut,
    ParticipantArrangements,
    PreviewArrangement,
    PreviewIn,
    PreviewOut,
    PreviewTicketIn,
    SceneOverlay,
    StudyName,
    StudySummary,
    TestRunOut,
)

DASHBOARD_DIR = STATIC_DIR / "dashboard"
VENDOR_DIR = STATIC_DIR / "vendor"
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}
# Scripts only from this origin (the key in sessionStorage is what an injected script would
# take); inline styles for the plot and table libraries; the 3D preview frames the viser app,
# which runs on its own port.
PAGE_HEADERS = {
    "Cache-Control": "no-cache",
    "Content-Security-Policy": "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; frame-src http: https:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}

router = APIRouter(tags=["researcher"])
pages = APIRouter(tags=["dashboard"], include_in_schema=False)


@router.get("/api/studies/{study}/summary")
def study_summary(
    study: StudyName,
    session: SessionDep,
    key: StudyResearcherDep,
    idle_minutes: Annotated[int, Query(ge=1, le=7 * 24 * 60, description="idle this long: a drop-out")] = 30,
    include_tests: Annotated[bool, Query(description="count researchers' test runs too")] = False,
) -> StudySummary:
    return summaries.study_summary(session, crud.get_study(session, study), idle_minutes, include_tests=include_tests)


@router.post("/api/studies/{study}/test-runs", status_code=status.HTTP_201_CREATED)
def try_the_study(
    study: StudyName, request: Request, session: SessionDep, key: StudyResearcherDep, settings: SettingsDep
) -> TestRunOut:
    """A researcher's test run: a one-time link (7 days) that opens the study as a participant
    sees it, its consent first, also while the study is closed to participants (any key that
    reaches the study, as for editing it). Agreeing enrols the test run (`participant_id`),
    marked `test_run` in the participant list and left out of the study's counts, the summary,
    the overlay and exports unless asked for (`include_tests`); delete it as any participant.
    Declining stores nothing."""

    with writing(session):
        participant_id, ticket, expires_at = crud.create_test_run(session, crud.get_study(session, study))
        crud.audit(session, key.name, "test_run", f"{study}/{participant_id}")
    base = (settings.public_url or str(request.base_url)).rstrip("/")
    return TestRunOut(participant_id=participant_id, url=test_run_url(base, study, ticket), expires_at=expires_at)


@router.get("/api/studies/{study}/consent-versions")
def consent_versions(study: StudyName, session: SessionDep, key: StudyResearcherDep) -> list[ConsentVersionOut]:
    """Every consent text the study has had, oldest first, with how many participants agreed to
    each (test runs left out)."""
    return summaries.consent_versions(session, crud.get_study(session, study))


@router.get("/api/studies/{study}/scenes")
def study_scenes(study: StudyName, session: SessionDep, key: StudyResearcherDep) -> list[dict]:
    """The study's scene definitions (sim_scenes schema), in order, at the versions it pins."""
    return [crud.scene_of(link.scene).model_dump(mode="json") for link in crud.get_study(session, study).scene_links]


@router.get("/api/studies/{study}/participants/{participant_id}")
def participant_arrangements(
    study: StudyName, participant_id: str, session: SessionDep, key: StudyResearcherDep
) -> ParticipantArrangements:
    return summaries.participant_arrangements(session, crud.get_study(session, study), participant_id)


@router.get("/api/studies/{study}/scenes/{scene}/overlay")
def scene_overlay(
    study: StudyName,
    scene: str,
    session: SessionDep,
    key: StudyResearcherDep,
    settings: SettingsDep,
    drafts: bool = False,
    include_tests: bool = False,
) -> SceneOverlay:
    return summaries.scene_overlay(
        session, crud.get_study(session, study), scene, settings.data_dir, include_drafts=drafts, include_tests=include_tests
    )


def static_file(folder, relative: str) -> FileResponse:  # a Path
    """A file under `folder` (no way out of it) with its media type, or a 404."""
    path = (folder / (relative or "index.html")).resolve()
    if folder.resolve() not in path.parents or not path.is_file() or path.suffix not in MEDIA_TYPES:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=PAGE_HEADERS)


@router.post("/api/studies/{study}/participants/{participant_id}/preview", status_code=status.HTTP_201_CREATED)
def issue_preview(
    study: StudyName,
    participant_id: str,
    body: PreviewIn,
    request: Request,
    session: SessionDep,
    key: StudyResearcherDep,
    settings: SettingsDep,
) -> PreviewOut:
    """A one-time link (10 minutes) to a read-only 3D view of the participant's arrangement of
    `scene` in the viser app (server/ui/preview.py). The ticket names the arrangement only."""
    found = summaries.participant_arrangements(session, crud.get_study(session, study), participant_id)
    if not any(a.scene == body.scene for a in found.arrangements):
        raise crud.NotFound(f"participant {participant_id} has no saved arrangement of scene {body.scene!r}")
    ticket = handoffs.issue(session, "preview", study, f"{participant_id} {body.scene}")
    base = ui_base_url(request.url.scheme, request.url.hostname, settings.ui_public_url, settings.ui_port)
    return PreviewOut(url=viser_link(base, PREVIEW_PARAM, ticket))


@router.post("/api/preview/redeem", responses={404: {"description": "unknown, used or expired ticket"}})
def redeem_preview(body: PreviewTicketIn, session: SessionDep) -> PreviewArrangement:
    """The 3D app's side of a preview: the ticket, used once, for the arrangement it names. No
    credential: the ticket is one (192 random bits, 10 minutes, one arrangement, read-only)."""
    handoff = handoffs.redeem(session, "preview", body.ticket)
    if handoff is None:
        raise crud.NotFound("the preview ticket is unknown, used or expired; open the 3D view again from the dashboard")
    participant_id, _, scene_id = handoff.token.partition(" ")
    study = crud.get_study(session, handoff.study)
    found = summaries.participant_arrangements(session, study, participant_id)
    arrangement = next((a for a in found.arrangements if a.scene == scene_id), None)
    link = next((s for s in study.scene_links if s.scene.scene_id == scene_id), None)
    if arrangement is None or link is None:
        raise crud.NotFound(f"participant {participant_id} has no saved arrangement of scene {scene_id!r} any more")
    return PreviewArrangement(
        study=study.name,
        participant_id=participant_id,
        scene=crud.scene_of(link.scene).model_dump(mode="json"),
        arrangement=arrangement,
    )


@pages.get("/")
def root_page() -> RedirectResponse:
    """The server's address leads to the dashboard (a participant comes with a study link)."""
    return RedirectResponse("/dashboard", status_code=status.HTTP_307_TEMPORARY_REDIRECT)


@pages.get("/dashboard")
def dashboard_page() -> FileResponse:
    return static_file(DASHBOARD_DIR, "index.html")


@pages.get("/dashboard/{relative:path}")
def dashboard_asset(relative: str) -> FileResponse:
    return static_file(DASHBOARD_DIR, relative)


@pages.get("/static/vendor/{relative:path}")
def vendor_asset(relative: str) -> FileResponse:
    return static_file(VENDOR_DIR, relative)
