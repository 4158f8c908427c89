"""Prediction service (researcher key: robots and scripts of the lab) and model versions."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials

from server import crud, model_registry
from server.db import writing
from server.deps import Credentials, ResearcherDep, SessionDep, get_researcher
from server.predict import Prepared, predict_async, prepare
from server.schemas import ModelVersionOut, PredictIn, PredictOut, StudyName

router = APIRouter(tags=["predictions"])
ModelVersionNumber = Annotated[int, Path(ge=1, le=2**31 - 1, description="the study's model version")]


def version_out(row) -> ModelVersionOut:  # noqa: ANN001
    return ModelVersionOut(
        version=row.version, method=row.method, scenes=row.scenes, active=row.active,
        dataset_hash=row.dataset_hash, metrics=row.metrics, created_at=row.created_at,
    )  # fmt: skip


async def bearer_present(credentials: Credentials) -> HTTPAuthorizationCredentials:
    """401 for a request without any key before its body is looked at (as deps.get_researcher
    does for the other routes); the key itself is checked with the database work below."""
    if credentials is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "a researcher key is required (Authorization: Bearer <key>)",
                            headers={"WWW-Authenticate": "Bearer"})  # fmt: skip
    return credentials


@router.post("/predict")
async def predict_arrangement(
    body: PredictIn, request: Request, credentials: Annotated[HTTPAuthorizationCredentials, Depends(bearer_present)]
) -> PredictOut:
    """A pose per target object for the user whose examples are given (inline, or a participant's
    stored arrangements). Objects may be any names in the word-embedding vocabulary."""
    # The database part (the researcher check of deps.get_researcher included) in one worker
    # thread and one session; the model part is awaited on the event loop (server/predict.py).
    prepared = await run_in_threadpool(_checked_request, request, credentials, body)
    return await predict_async(prepared)


def _checked_request(request: Request, credentials: HTTPAuthorizationCredentials | None, body: PredictIn) -> Prepared:
    with request.app.state.sessions() as session:
        get_researcher(session, credentials)
        return prepare(session, request.app.state.models, body)


@router.get("/api/studies/{study}/models")
def list_models(study: StudyName, session: SessionDep, key: ResearcherDep) -> list[ModelVersionOut]:
    return [version_out(v) for v in model_registry.versions(session, crud.get_study(session, study))]


@router.post("/api/studies/{study}/models/{version}/activate")
def activate_model(study: StudyName, version: ModelVersionNumber, session: SessionDep, key: ResearcherDep) -> ModelVersionOut:
    with writing(session):
        row = model_registry.activate_version(session, crud.get_study(session, study), version)
        crud.audit(session, key.name, "activate_model", f"{study} v{version}")
    return version_out(row)
