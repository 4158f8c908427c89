"""Study links: the landing page the REST app serves at /study/{study}.

The page (static/study.html + study.js) shows the study's consent text, enrols through
POST /api/studies/{study}/enrol only after consent, shows the instructions, keeps the participant
token in this origin's localStorage (so the same link resumes later without a second consent) and
hands over to the 3D app with a one-time ticket (server/handoffs.py). Include with
`app.include_router(server.ui.pages.router)`.
"""

from __future__ import annotations

import html
import json
from importlib import import_module
from importlib.util import find_spec
from urllib.parse import quote, urlsplit

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import FileResponse, HTMLResponse

from server import crud, handoffs
from server.config import STATIC_DIR
from server.deps import Credentials, SessionDep, SettingsDep

router = APIRouter(tags=["study pages"], include_in_schema=False)

ASSETS = {"study.css": "text/css", "study.js": "text/javascript", "favicon.svg": "image/svg+xml"}
_running_ui_ports: list[int] = []


def remember_running_ui(port: int) -> None:
    _running_ui_ports.append(port)


def forget_running_ui(port: int) -> None:
    if port in _running_ui_ports:
        _running_ui_ports.remove(port)


def ui_base_url(request: Request, ui_public_url: str | None, ui_port: int) -> str:
    """Where participants reach the 3D app: the configured URL, else this page's host name with
    the port of the running viser app."""
    if ui_public_url:
        return ui_public_url.rstrip("/")
    port = _running_ui_ports[-1] if _running_ui_ports else ui_port
    host = request.url.hostname or "127.0.0.1"
    if ":" in host:
        host = f"[{host}]"
    return f"{request.url.scheme}://{host}:{port}"


def viser_link(ui_base: str, study: str, ticket: str) -> str:
    """The 3D app's URL carrying the ticket inside its `?websocket=` URL (see viser_compat)."""
    parts = urlsplit(ui_base)
    ws_scheme = "wss" if parts.scheme == "https" else "ws"
    websocket = f"{ws_scheme}://{parts.netloc}{parts.path.rstrip('/')}/?handoff={study}.{ticket}"
    return f"{ui_base}/?websocket={quote(websocket, safe='')}"


def html_page(title: str, body_html: str, config: dict | None = None, status_code: int = 200) -> HTMLResponse:
    template = (STATIC_DIR / "study.html").read_text(encoding="utf-8")
    # JSON inside <script>: escape '<' so no text can close the script element.
    config_json = json.dumps(config or {}).replace("<", "\\u003c")
    page = (
        template.replace("{{title}}", html.escape(title))
        .replace("{{body}}", body_html)
        .replace("{{config}}", config_json)
    )
    return HTMLResponse(page, status_code=status_code, headers={"Cache-Control": "no-store"})


def message_page(title: str, message: str, status_code: int) -> HTMLResponse:
    body = (
        f'<section class="card"><h1>{html.escape(title)}</h1>'
        f"<p>{html.escape(message)}</p></section>"
    )
    return html_page(title, body, status_code=status_code)


@router.get("/study/_assets/{name}")
def study_asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return FileResponse(STATIC_DIR / name, media_type=ASSETS[name], headers={"Cache-Control": "no-cache"})


@router.get("/study/{study}", response_class=HTMLResponse)
def study_landing(study: str, session: SessionDep) -> HTMLResponse:
    try:
        row = crud.get_study(session, study)
    except crud.NotFound:
        return message_page(
            "Study link not valid",
            "This study link is not valid. Please check that you copied the whole link, "
            "or contact the researcher who sent it.",
            status.HTTP_404_NOT_FOUND,
        )
    if row.status != "open":
        return message_page(
            "Study closed",
            "This study is not taking part in new sessions any more. Thank you for your interest. "
            "Nothing about you has been stored.",
            status.HTTP_410_GONE,
        )
    config = {
        "study": row.name,
        "title": row.title or row.name,
        "consent_text": row.consent_text,
        "instructions": row.instructions,
        "scenes": len(row.scene_links),
    }
    return html_page(row.title or row.name, '<main id="app" aria-live="polite"></main>', config)


@router.post("/study/{study}/handoff")
def study_handoff(
    study: str, request: Request, session: SessionDep, settings: SettingsDep, credentials: Credentials
) -> dict:
    """Exchange the participant token (Bearer) for a one-time link to the 3D app."""
    participant = crud.participant_for_token(session, credentials.credentials) if credentials else None
    if participant is None or participant.study.name != study:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "the participant token is unknown for this study")
    ticket = handoffs.issue(session, "participant", study, credentials.credentials)  # type: ignore[union-attr]
    base = ui_base_url(request, getattr(settings, "ui_public_url", None), settings.ui_port)
    return {"url": viser_link(base, study, ticket)}


# Other front ends' pages (e.g. rating links) join this router: a module listed here that
# defines `pages_router` (an APIRouter) is included when installed. They may reuse html_page /
# message_page and viser_link from this module.
OPTIONAL_PAGES = ("server.ui.rating",)


def _include_optional_pages() -> None:
    for module_name in OPTIONAL_PAGES:
        if find_spec(module_name) is not None:
            module = import_module(module_name)
            if hasattr(module, "pages_router"):
                router.include_router(module.pages_router)


_include_optional_pages()
