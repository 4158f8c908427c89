"""The pages the REST app serves around the 3D app: study links (/study/{study}) and rating
links (/rate), and the frame page each hands over to (/study/{study}/3d, /rate/3d).

The study page (static/study.html + study.js) shows the study's consent text, enrols through
POST /api/studies/{study}/enrol only after consent, shows the instructions, keeps the participant
token in this origin's localStorage (so the same link resumes later without a second consent) and
hands over to the 3D app with a one-time ticket (server/handoffs.py). The rating page
(static/rate.js) does the same for a rater token.

The frame page (static/simulator.js) shows a branded loading screen until the 3D app says it is
interactive, with the viser app in an iframe underneath: nothing of viser's own screens shows
while it connects, and the one-time link (in the URL fragment, never sent to a server) leaves the
address bar at once. A reload of the frame page asks for a fresh ticket. Include with
`app.include_router(server.api.pages.router)`.
"""

from __future__ import annotations

import html
import json

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import FileResponse, HTMLResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import crud, handoffs, ratings
from server import models as m
from server.config import STATIC_DIR
from server.api.participant import TEST_LINK_USED
from server.api.research import TEST_RUN_PARAM
from server.deps import Credentials, SessionDep, SettingsDep
from server.links import HANDOFF_PARAM, RATER_PARAM, frame_link, ui_base_url, viser_link

router = APIRouter(tags=["study pages"], include_in_schema=False)

ASSETS = {
    "study.css": "text/css",
    "study.js": "text/javascript",
    "favicon.svg": "image/svg+xml",
    "simulator.js": "text/javascript",
    "rate.js": "text/javascript",
}


LOADING_HTML = (
    '<div id="loading" class="loading" role="status" aria-live="polite">'
    '<div class="loading-card"><div class="loading-logo" aria-hidden="true">▦</div>'
    '<h1>Preparing your scene…</h1><div class="loading-bar"><span></span></div>'
    '<p class="muted">This takes a few seconds.</p></div></div>'
)
STUDY_FRAME_TITLE = "Your scenes"
RATING_TITLE = "Rating study"


def frame_page(title: str, config: dict) -> HTMLResponse:
    """The loading screen + iframe page (static/simulator.js); `config` names the hand-off route
    (`handoff`), where to go without a token (`back`) and how the token is kept (`token_key`,
    `token_field`)."""
    body = LOADING_HTML + '<script src="/study/_assets/simulator.js" defer></script>'
    return html_page(title, body, {"frame": True, **config})


def frame_template(title: str) -> str:
    """The frame page's body for a landing page that turns into it on "Start" (static/simulator.js
    `open`): no second page to load before the 3D app's page is asked for."""
    return f'<template id="frame-page" data-title="{html.escape(page_title(title), quote=True)}">{LOADING_HTML}</template>'


def page_title(title: str) -> str:
    return f"{title} · TidySim"


def html_page(title: str, body_html: str, config: dict | None = None, status_code: int = 200) -> HTMLResponse:
    template = (STATIC_DIR / "study.html").read_text(encoding="utf-8")
    # JSON inside <script>: escape '<' so no text can close the script element.
    config_json = json.dumps(config or {}).replace("<", "\\u003c")
    page = (
        template.replace("{{title}}", html.escape(page_title(title)))
        .replace("{{body}}", body_html)
        .replace("{{config}}", config_json)
    )
    return HTMLResponse(page, status_code=status_code, headers={"Cache-Control": "no-store"})


def message_card(title: str, message: str) -> str:
    return f'<section class="card"><h1>{html.escape(title)}</h1><p>{html.escape(message)}</p></section>'


def message_page(title: str, message: str, status_code: int) -> HTMLResponse:
    return html_page(title, message_card(title, message), status_code=status_code)


@router.get("/study/_assets/{name}")
def study_asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return FileResponse(STATIC_DIR / name, media_type=ASSETS[name], headers={"Cache-Control": "no-cache"})


def already_enrolled(session: Session, study: m.Study, external_id: str | None) -> bool:
    """An external id (a Prolific PID in the link) some participant of the study enrolled with."""
    if not external_id:
        return False
    enrolled = select(m.ParticipantRow.id).where(
        m.ParticipantRow.study_id == study.id, m.ParticipantRow.external_id == external_id
    )
    return session.scalar(enrolled.limit(1)) is not None


def as_sentence(text: str) -> str:
    """A message for a page: a capital first letter and a full stop."""
    text = text.strip()
    text = text[:1].upper() + text[1:]
    return text if text.endswith((".", "!", "?")) else text + "."


@router.get("/study/{study}", response_class=HTMLResponse)
def study_landing(study: str, request: Request, session: SessionDep) -> HTMLResponse:
    try:
        row = crud.get_study(session, study)
    except crud.NotFound:
        return message_page(
            "Study link not valid",
            "This study link is not valid. Please check that you copied the whole link, or contact the researcher who sent it.",
            status.HTTP_404_NOT_FOUND,
        )
    # A researcher's test run (Try the study) sees the study as a participant would, consent
    # first, open or not; a used or expired test link never falls back to a real enrolment.
    test_ticket = request.query_params.get(TEST_RUN_PARAM)
    test_run = test_ticket is not None and handoffs.is_live(session, "test_run", row.name, test_ticket)
    if test_ticket is not None and not test_run:
        return message_page("This test link cannot be used", as_sentence(TEST_LINK_USED), status.HTTP_404_NOT_FOUND)
    if row.status != "open" and not test_run:
        # The card is all a participant sees; study.js replaces it only for a researcher's test
        # run this browser holds (enrolled through its test link), which goes on as before.
        card = message_card(
            "Study closed",
            "This study is not taking part in new sessions any more. Thank you for "
            "your interest. Nothing about you has been stored.",
        )
        config = {
            "study": row.name,
            "title": row.title or row.name,
            "instructions": row.instructions,
            "scenes": len(row.scene_links),
            "closed": True,
        }
        return html_page(
            "Study closed", f'<main id="app" aria-live="polite">{card}</main>', config, status_code=status.HTTP_410_GONE
        )
    config = {
        "study": row.name,
        "title": row.title or row.name,
        "consent_text": row.consent_text,
        "instructions": row.instructions,
        "scenes": len(row.scene_links),
        "ask_for_computer": row.ask_for_computer,  # study.js: phones and tablets see no consent
        # the version of the consent shown: an enrolment after the researcher changed it is refused
        "consent_version": crud.consent_version_of(session, row) or None,
        "consent_changed": crud.CONSENT_CHANGED,
        "test_run": test_run,  # study.js: the consent enrols the test run of the link's ticket
    }
    # A known id is told before the consent is shown (the browser that enrolled it holds its
    # token and resumes; any other is refused by the enrolment anyway, after its consent).
    external_id = request.query_params.get("PROLIFIC_PID") or request.query_params.get("external_id")
    if already_enrolled(session, row, external_id):
        config["already_enrolled"] = as_sentence(crud.ALREADY_ENROLLED)
    body = '<main id="app" aria-live="polite"></main>' + frame_template(STUDY_FRAME_TITLE)
    return html_page(row.title or row.name, body, config)


@router.post("/study/{study}/handoff")
def study_handoff(study: str, request: Request, session: SessionDep, settings: SettingsDep, credentials: Credentials) -> dict:
    """Exchange the participant token (Bearer) for a one-time link to the 3D app."""
    participant = crud.participant_for_token(session, credentials.credentials) if credentials else None
    if credentials is None or participant is None or participant.study.name != study:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "the participant token is unknown for this study")
    ticket = handoffs.issue(session, "participant", study, credentials.credentials)
    base = ui_base_url(request.url.scheme, request.url.hostname, settings.ui_public_url, settings.ui_port)
    return {"url": frame_link(f"/study/{study}/3d", viser_link(base, HANDOFF_PARAM, f"{study}.{ticket}"))}


@router.get("/study/{study}/3d", response_class=HTMLResponse)
def study_frame(study: str) -> HTMLResponse:
    return frame_page(
        STUDY_FRAME_TITLE,
        {
            "handoff": f"/study/{study}/handoff",
            "back": f"/study/{study}",
            "token_key": f"tidysim:{study}",
            "token_field": "token",
        },
    )


# --- rating links ---------------------------------------------------------------------------


@router.get("/rate", response_class=HTMLResponse)
def rater_landing() -> HTMLResponse:
    body = '<main id="app" aria-live="polite"></main><script src="/study/_assets/rate.js" defer></script>'
    return html_page(RATING_TITLE, body + frame_template(RATING_TITLE), {"rater": True})


@router.post("/rate/handoff")
def rater_handoff(request: Request, session: SessionDep, settings: SettingsDep, credentials: Credentials) -> dict:
    """Exchange the rater token (Bearer) for a one-time link to the 3D rating view."""

    if credentials is None or ratings.rater_for_token(session, credentials.credentials) is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "the rater token is unknown")
    ticket = handoffs.issue(session, "rater", "", credentials.credentials)
    base = ui_base_url(request.url.scheme, request.url.hostname, settings.ui_public_url, settings.ui_port)
    return {"url": frame_link("/rate/3d", viser_link(base, RATER_PARAM, ticket))}


@router.get("/rate/3d", response_class=HTMLResponse)
def rater_frame() -> HTMLResponse:
    return frame_page(RATING_TITLE, {"handoff": "/rate/handoff", "back": "/rate", "token_key": "tidysim-rater"})
