"""Rating study: researchers create rounds and read results; raters rate with their own token."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status

from server import crud, ratings
from server import models as m
from server.db import writing
from server.deps import Credentials, ResearcherDep, SessionDep, SettingsDep, StudyResearcherDep
from server.schemas import (
    RaterItems,
    RatingIn,
    RatingOut,
    RatingResults,
    RatingRoundIn,
    RatingRoundOut,
    RatingRoundSummary,
    StudyName,
)
from server.ui.pages import rater_link

router = APIRouter(tags=["rating study"])


def get_rater(session: SessionDep, credentials: Credentials) -> m.Rater:
    if credentials is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "a rater token is required", headers={"WWW-Authenticate": "Bearer"})
    rater = ratings.rater_for_token(session, credentials.credentials)
    if rater is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "the rater token is unknown", headers={"WWW-Authenticate": "Bearer"})
    return rater


RaterDep = Annotated[m.Rater, Depends(get_rater)]


@router.post("/api/studies/{study}/rating-rounds", status_code=status.HTTP_201_CREATED)
def create_round(
    study: StudyName, body: RatingRoundIn, request: Request, session: SessionDep, key: StudyResearcherDep,
    settings: SettingsDep,
) -> RatingRoundOut:
    """Generates every arrangement to rate (fits the baselines; may take a minute)."""
    created = ratings.create_round(session, crud.get_study(session, study), body, actor=key.name)
    base = (settings.public_url or str(request.base_url)).rstrip("/")  # as for resume links
    for rater in created.raters:
        rater.url = rater_link(base, rater.token)
    return created


@router.get("/api/studies/{study}/rating-rounds")
def list_rounds(study: StudyName, session: SessionDep, key: StudyResearcherDep) -> list[RatingRoundSummary]:
    """The study's rounds, newest first, with every rater's progress (never their tokens)."""
    return ratings.rounds_of(session, crud.get_study(session, study))


@router.get(
    "/api/rating-rounds/{name}/results",
    response_model=RatingResults,
    responses={200: {"content": {"text/csv": {}}, "description": "aggregated results, or one row per rating as CSV"}},
)
def round_results(name: StudyName, session: SessionDep, key: ResearcherDep, format: Literal["json", "csv"] = "json"):
    round_ = ratings.get_round(session, name)
    study = session.get(m.Study, round_.study_id)
    if study is None or not key.may(study.name):  # a study-scoped key meets other rounds as unknown
        raise crud.NotFound(f"no rating round named {name!r}")
    if format == "csv":
        return Response(ratings.ratings_csv(session, round_), media_type="text/csv")
    return ratings.results(session, round_)


@router.get("/api/rater/items")
def rater_items(rater: RaterDep, session: SessionDep) -> RaterItems:
    return ratings.rater_items(session, rater)


@router.put("/api/rater/items/{item_id}")
def rate_item(item_id: str, body: RatingIn, rater: RaterDep, session: SessionDep) -> RatingOut:
    with writing(session):
        return ratings.rate(session, rater, item_id, body)


@router.post("/api/rater/submit")
def submit_ratings(rater: RaterDep, session: SessionDep) -> dict[str, str]:
    with writing(session):
        ratings.submit(session, rater)
    return {"state": "finished"}
