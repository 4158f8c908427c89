"""FastAPI dependencies: database session, researcher and participant authentication."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server import crud
from server import models as m
from server.config import Settings
from server.schemas import StudyName

bearer = HTTPBearer(auto_error=False, description="participant token or researcher key")
MISSING_CREDENTIAL = "a credential is required (Authorization: Bearer <token or key>)"


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    # Write routes wrap their work in db.writing(), which commits before they answer, so an
    # acknowledged write is durable; whatever else is left open is rolled back on close.
    with request.app.state.sessions() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
SessionDep = Annotated[Session, Depends(get_session)]
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def _unauthorised(message: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, message, headers={"WWW-Authenticate": "Bearer"})


def _release_connection(session: Session) -> None:
    """End the read transaction of the credential lookup, handing its pooled connection back.
    FastAPI runs a sync dependency and the endpoint in separate worker-thread calls; under load a
    request can wait seconds for a thread between the two. Holding a connection meanwhile let
    the waiting requests take every pooled connection while the threads that had started
    waited for one: pool timeouts (503) at 200 participants. Loaded objects stay usable
    (expire_on_commit=False); the endpoint's first query takes a connection again."""
    session.commit()


def get_researcher(session: SessionDep, credentials: Credentials) -> crud.Researcher:
    if credentials is None:
        raise _unauthorised("a researcher key is required (Authorization: Bearer <key>)")
    key = crud.researcher_for_key(session, credentials.credentials)
    if key is None:
        raise _unauthorised("the researcher key is unknown or revoked")
    _release_connection(session)
    return key


def participant_for(session: Session, credentials: HTTPAuthorizationCredentials | None) -> m.ParticipantRow:
    """The participant whose token the request carries, or a 401."""
    if credentials is None:
        raise _unauthorised("a participant token is required (Authorization: Bearer <token>)")
    participant = crud.participant_for_token(session, credentials.credentials)
    if participant is None:
        raise _unauthorised("the participant token is unknown")
    return participant


def get_participant(session: SessionDep, credentials: Credentials) -> m.ParticipantRow:
    participant = participant_for(session, credentials)
    _release_connection(session)
    return participant


async def bearer_present(credentials: Credentials) -> HTTPAuthorizationCredentials:
    """401 for a request without any credential, before its body is looked at. For the hot-path
    routes that check the credential itself together with their database work (one worker
    thread and one session per request): there a wrong token with an invalid body gets the 422."""
    if credentials is None:
        raise _unauthorised(MISSING_CREDENTIAL)
    return credentials


ResearcherDep = Annotated[crud.Researcher, Depends(get_researcher)]


def get_study_researcher(study: StudyName, key: ResearcherDep) -> crud.Researcher:
    """The key of a route on one study (path parameter `study`): a study-scoped key meets any
    other study as if it did not exist (404, the same answer as for an unknown name)."""
    if not key.may(study):
        raise crud.NotFound(f"no study named {study!r}")
    return key


StudyResearcherDep = Annotated[crud.Researcher, Depends(get_study_researcher)]
ParticipantDep = Annotated[m.ParticipantRow, Depends(get_participant)]
PresentCredentials = Annotated[HTTPAuthorizationCredentials, Depends(bearer_present)]
