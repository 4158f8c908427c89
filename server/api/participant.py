"""Participant endpoints: enrol, load scenes, autosave, submit, finish. Each request is
authorised by the participant's own token and touches only that participant's rows."""

from __future__ import annotations

import re

from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Receive, Scope, Send

from server import crud, handoffs
from server import models as m
from server.api.predict import parse_json_body
from server.db import writing
from server.deps import Credentials, ParticipantDep, PresentCredentials, SessionDep
from server.errors import error_response
from server.ratelimit import enrol_limit
from server.schemas import (
    ArrangementOut,
    EnrolIn,
    EnrolOut,
    FinishOut,
    HandoffIn,
    HandoffOut,
    ParticipantMe,
    SaveIn,
    SaveOut,
    SceneProgress,
    SceneWithDraft,
    StudyName,
)
from sim_scenes.dataset import Placement
from sim_scenes.schema import SLUG

router = APIRouter(tags=["participant"])
TEST_LINK_USED = "this test link was used already or has expired: start a new test run with Try the study on the dashboard"


@router.post(
    "/api/studies/{study}/enrol",
    status_code=status.HTTP_201_CREATED,
    responses={200: {"model": EnrolOut, "description": "enrolled again with `resume_token`"}},
)
def enrol(
    study: StudyName, body: EnrolIn, session: SessionDep, request: Request, response: Response, credentials: Credentials
) -> EnrolOut:
    """Public: consent is the only requirement, and the study must be open. Marking a
    participant `simulated` takes a researcher key of the study (`tidysim simulate`): a
    participant could hide from analyses. `test_run_ticket` (a researcher's Try the study link)
    enrols that test run instead, whether the study is open or not, and is used up."""
    enrol_limit(request)
    prolific = crud.ProlificIds(body.prolific_study_id, body.prolific_session_id)
    with writing(session):
        row = crud.get_study(session, study)
        test_run = None
        if body.test_run_ticket is not None:
            handoff = handoffs.claim(session, "test_run", body.test_run_ticket)
            if handoff is None or handoff.study != row.name:
                raise crud.NotFound(TEST_LINK_USED)
            test_run = handoff.token
        elif body.simulated:
            key = crud.researcher_for_key(session, credentials.credentials) if credentials else None
            if key is None or not key.may(study):
                raise crud.Forbidden("only a researcher key of this study may enrol simulated participants")
        participant, token, created = crud.enrol(
            session,
            row,
            body.external_id,
            body.simulated,
            resume_token=body.resume_token,
            prolific=prolific,
            consent_version=body.consent_version,
            test_run=test_run,
        )
    if not created:
        response.status_code = status.HTTP_200_OK
    return EnrolOut(participant_id=participant.public_id, token=token, study=study)


@router.post("/api/handoff/redeem", responses={404: {"description": "unknown, used or expired ticket"}})
def redeem_handoff(body: HandoffIn, session: SessionDep) -> HandoffOut:
    """The 3D app's side of a hand-off (server/handoffs.py): the ticket from its link, used once,
    for the token it was issued for. The ticket is the credential (192 random bits, 10 minutes;
    a researcher-issued resume link's ticket: 7 days)."""
    handoff = handoffs.redeem(session, body.kind, body.ticket)
    if (
        handoff is not None
        and body.kind in ("participant", "resume")
        and crud.participant_for_token(session, handoff.token) is None
    ):
        handoff = None  # the participant was deleted since: their links end with them
    if handoff is None:
        raise crud.NotFound("the ticket is unknown, used or expired; open your link again")
    return HandoffOut(study=handoff.study, token=handoff.token)


@router.get("/api/participant/me")
def me(participant: ParticipantDep) -> ParticipantMe:
    arrangements = crud.ordered_arrangements(participant)
    nxt = crud.next_arrangement(participant)
    return ParticipantMe(
        participant_id=participant.public_id,
        study=participant.study.name,
        study_title=participant.study.title,
        instructions=participant.study.instructions,
        state=participant.state,
        scenes=[
            SceneProgress(
                scene=a.scene.scene_id,
                title=a.scene.definition.get("title", a.scene.scene_id),
                state="submitted" if a.state == "submitted" else ("draft" if a.revision else "todo"),
                revision=a.revision,
            )
            for a in arrangements
        ],
        next_scene=nxt.scene.scene_id if nxt else None,
        test_run=participant.test_run,
    )


def _scene_with_draft(participant: m.ParticipantRow, row: m.ArrangementRow | None) -> SceneWithDraft:
    arrangements = crud.ordered_arrangements(participant)
    if row is None:
        return SceneWithDraft(scene=None, position=None, total=len(arrangements), arrangement=None)
    return SceneWithDraft(
        scene=row.scene.definition,
        position=arrangements.index(row),
        total=len(arrangements),
        arrangement=ArrangementOut(
            scene=row.scene.scene_id,
            scene_version=row.scene.version,
            state=row.state,
            seq=row.seq,
            revision=row.revision,
            placements=[Placement(object=p.object_id, x=p.x, y=p.y, z=p.z, yaw=p.yaw, placed=p.placed) for p in row.placements],
        ),
    )


@router.get("/api/participant/scenes/next")
def next_scene(participant: ParticipantDep) -> SceneWithDraft:
    return _scene_with_draft(participant, crud.next_arrangement(participant))


@router.get("/api/participant/scenes/{scene}")
def get_scene(scene: StudyName, participant: ParticipantDep, session: SessionDep) -> SceneWithDraft:
    return _scene_with_draft(participant, crud.arrangement(session, participant, scene))


@router.put("/api/participant/scenes/{scene}/draft")
async def save_draft(scene: StudyName, body: SaveIn, request: Request, credentials: PresentCredentials) -> SaveOut:
    return await run_in_threadpool(_save, request, credentials, scene, body, False)


@router.post("/api/participant/scenes/{scene}/submit")
async def submit(scene: StudyName, body: SaveIn, request: Request, credentials: PresentCredentials) -> SaveOut:
    return await run_in_threadpool(_save, request, credentials, scene, body, True)


_SAVE_PATH = re.compile(r"/api/participant/scenes/([^/]{1,100})/(draft|submit)")
_SCENE_NAME = re.compile(SLUG)


class SaveFastPath:
    """Serves autosaves and submits ahead of FastAPI's routing, dependency and response machinery,
    which cost about a third of a save's CPU (profiled with py-spy, docs/benchmarks.md), as
    PredictFastPath does for /predict: the same `_save` as the routes above, which stay declared
    for the OpenAPI schema. A request it would not answer exactly as they do (another method, a
    scene name off the pattern, no Bearer credential, a body not sent as JSON) goes on to them."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        match = _SAVE_PATH.fullmatch(scope["path"]) if scope["type"] == "http" else None
        submit = match is not None and match[2] == "submit"
        if match is None or scope["method"] != ("POST" if submit else "PUT") or not _SCENE_NAME.fullmatch(match[1]):
            return await self.app(scope, receive, send)
        request = Request(scope, receive)
        scheme, _, secret = (request.headers.get("authorization") or "").partition(" ")
        content_type = request.headers.get("content-type") or ""
        if scheme.lower() != "bearer" or not secret or content_type.split(";")[0].strip().lower() != "application/json":
            return await self.app(scope, receive, send)
        try:
            body = parse_json_body(SaveIn, await request.body(), content_type)
            credentials = HTTPAuthorizationCredentials(scheme=scheme, credentials=secret)
            response = Response(
                (await run_in_threadpool(_save, request, credentials, match[1], body, submit)).model_dump_json(),
                media_type="application/json",
            )
        except ClientDisconnect:  # the client went away before sending its body: nobody to answer
            return
        except Exception as exc:
            error = error_response(exc)
            if error is None:  # a bug: a 500, as from the routes
                raise
            response = error
        await response(scope, receive, send)


def _save(request: Request, credentials: HTTPAuthorizationCredentials, scene: str, body: SaveIn, submit: bool) -> SaveOut:
    # The autosave hot path: token check and save in one worker thread and one session (the sync
    # session + participant dependencies would cost four thread hops and two checkouts). The
    # token is checked before the write transaction: on SQLite, writers queue on one lock, and
    # the check was a third of the time each of them held it.
    with request.app.state.sessions() as session:
        participant = crud.saver_for_token(session, credentials.credentials)
        if participant is None:
            raise crud.Unauthorised("the participant token is unknown")
        with writing(session):
            return crud.save_arrangement(session, participant, scene, body, submit=submit)


@router.post("/api/participant/finish")
def finish(participant: ParticipantDep, session: SessionDep) -> FinishOut:
    with writing(session):
        study = crud.finish(session, participant)
    return FinishOut(completion_code=study.completion_code, redirect_url=study.redirect_url)
