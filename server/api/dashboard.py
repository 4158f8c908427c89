"""The researcher dashboard: its page (/dashboard, static/dashboard/) and the vendored front-end
libraries (/static/vendor/). The page holds no data: it signs in with a researcher key kept in
the tab's sessionStorage and reads everything through the REST API."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import FileResponse

from server.config import STATIC_DIR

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

router = APIRouter(tags=["dashboard"], include_in_schema=False)


def static_file(folder, relative: str) -> FileResponse:  # noqa: ANN001 - a Path
    """A file under `folder` (no way out of it) with its media type, or a 404."""
    path = (folder / (relative or "index.html")).resolve()
    if folder.resolve() not in path.parents or not path.is_file() or path.suffix not in MEDIA_TYPES:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=PAGE_HEADERS)


@router.get("/dashboard")
def dashboard_page() -> FileResponse:
    return static_file(DASHBOARD_DIR, "index.html")


@router.get("/dashboard/{relative:path}")
def dashboard_asset(relative: str) -> FileResponse:
    return static_file(DASHBOARD_DIR, relative)


@router.get("/static/vendor/{relative:path}")
def vendor_asset(relative: str) -> FileResponse:
    return static_file(VENDOR_DIR, relative)
