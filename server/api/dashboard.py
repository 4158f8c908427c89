"""The researcher dashboard: its page (/dashboard, static/dashboard/), the vendored front-end
libraries (/static/vendor/) and the read-only summaries it shows (server/summaries.py). The page
holds no data: it signs in with a researcher key kept in the tab's sessionStorage and reads
everything through the REST API."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from fastapi.responses import FileResponse

from server import crud, summaries
from server.config import STATIC_DIR
from server.deps import SessionDep, SettingsDep, StudyResearcherDep
from server.schemas import ParticipantArrangements, SceneOverlay, StudyName, StudySummary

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
    study: StudyName, session: SessionDep, key: StudyResearcherDep,
    idle_minutes: Annotated[int, Query(ge=1, le=7 * 24 * 60, description="idle this long: a drop-out")] = 30,
) -> StudySummary:
    return summaries.study_summary(session, crud.get_study(session, study), idle_minutes)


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
    study: StudyName, scene: str, session: SessionDep, key: StudyResearcherDep, settings: SettingsDep,
    drafts: bool = False,
) -> SceneOverlay:
    return summaries.scene_overlay(session, crud.get_study(session, study), scene, settings.data_dir, include_drafts=drafts)


def static_file(folder, relative: str) -> FileResponse:  # noqa: ANN001 - a Path
    """A file under `folder` (no way out of it) with its media type, or a 404."""
    path = (folder / (relative or "index.html")).resolve()
    if folder.resolve() not in path.parents or not path.is_file() or path.suffix not in MEDIA_TYPES:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=PAGE_HEADERS)


@pages.get("/dashboard")
def dashboard_page() -> FileResponse:
    return static_file(DASHBOARD_DIR, "index.html")


@pages.get("/dashboard/{relative:path}")
def dashboard_asset(relative: str) -> FileResponse:
    return static_file(DASHBOARD_DIR, relative)


@pages.get("/static/vendor/{relative:path}")
def vendor_asset(relative: str) -> FileResponse:
    return static_file(VENDOR_DIR, relative)
