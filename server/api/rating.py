"""Rating study: researchers create rounds and read results; raters rate with their own token."""

from __future__ import annotations

from typing import Annotated, Any, Literal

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
from server.links import rater_link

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
    study: StudyName,
    body: RatingRoundIn,
    request: Request,
    session: SessionDep,
    key: StudyResearcherDep,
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


_RESULTS: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/csv": {}}, "description": "aggregated results, or one row per rating as CSV"}
}


def _results(session: SessionDep, round_: m.RatingRound, format: str) -> Response | RatingResults:
    if format == "csv":
        return Response(ratings.ratings_csv(session, round_), media_type="text/csv")
    return ratings.results(session, round_)


@router.get("/api/studies/{study}/rating-rounds/{name}/results", response_model=RatingResults, responses=_RESULTS)
def study_round_results(
    study: StudyName, name: StudyName, session: SessionDep, key: StudyResearcherDep, format: Literal["json", "csv"] = "json"
):
    """The results of the study's round of this name (round names are unique within a study)."""
    return _results(session, ratings.get_round(session, crud.get_study(session, study), name), format)


@router.get("/api/rating-rounds/{name}/results", response_model=RatingResults, responses=_RESULTS)
def round_results(name: StudyName, session: SessionDep, key: ResearcherDep, format: Literal["json", "csv"] = "json"):
    """The round of this name in the one study of the key's that has it; 409 naming the key's
    studies that do when there are several (rounds of studies the key does not reach are unknown)."""
    _, round_ = ratings.find_round(session, name, key.may)
    return _results(session, round_, format)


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
