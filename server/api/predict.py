"""Prediction service (researcher key: robots and scripts of the lab) and model versions."""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Path, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Receive, Scope, Send

from server import crud, model_registry
from server.db import writing
from server.deps import MISSING_CREDENTIAL, Credentials, SessionDep, SettingsDep, StudyResearcherDep
from server.errors import error_response
from server.schemas import ModelVersionOut, PredictIn, PredictOut, StudyName, UserSpaceOut
from server.user_space import user_space_of

M = TypeVar("M", bound=BaseModel)
router = APIRouter(tags=["predictions"])
ModelVersionNumber = Annotated[int, Path(ge=1, le=2**31 - 1, description="the study's model version")]


def version_out(row) -> ModelVersionOut:
    return ModelVersionOut(
        version=row.version,
        method=row.method,
        scenes=row.scenes,
        active=row.active,
        dataset_hash=row.dataset_hash,
        metrics=row.metrics,
        created_at=row.created_at,
    )


def inline_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The model's JSON schema with its $defs substituted in place: OpenAPI would resolve a
    "#/$defs/..." reference against the whole document, where there is none."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, list):
            return [resolve(v) for v in node]
        if not isinstance(node, dict):
            return node
        if "$ref" in node:
            siblings = {k: v for k, v in node.items() if k != "$ref"}
            return {**resolve(defs[node["$ref"].rsplit("/", 1)[1]]), **resolve(siblings)}
        return {k: resolve(v) for k, v in node.items()}

    return resolve(schema)


def parse_json_body(model: type[M], raw: bytes, content_type: str | None) -> M:
    """The body parsed and checked in one pass of pydantic-core (FastAPI's own body handling,
    json.loads then validation, costs several times more on this hot path); errors are the same
    422s FastAPI gives, located under "body"."""
    if content_type is None or content_type.split(";")[0].strip().lower() != "application/json":
        raise RequestValidationError(
            [{"loc": ("body",), "msg": "send the body as JSON (Content-Type: application/json)", "type": "content_type"}]
        )
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise RequestValidationError(
            [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False, include_input=False)]
        ) from None


PREDICT_BODY = {"requestBody": {"required": True, "content": {"application/json": {"schema": inline_schema(PredictIn)}}}}


def bearer_secret(authorization: str | None) -> str:
    """The credential of an `Authorization: Bearer <secret>` header (as fastapi's HTTPBearer reads it)."""
    scheme, _, secret = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not secret:
        raise crud.Unauthorised(MISSING_CREDENTIAL)
    return secret


async def serve_predict(request: Request) -> Response:
    """POST /predict, however it is reached (the route below, or PredictFastPath): no key at all is
    a 401 before the body is looked at; the key itself is checked with the batch's database work
    (server/predict.py), so a wrong key with an invalid body gets the 422."""
    try:
        secret = bearer_secret(request.headers.get("authorization"))
        body = parse_json_body(PredictIn, await request.body(), request.headers.get("content-type"))
        answer = await request.app.state.predictions.predict(secret, body)
    except Exception as exc:
        response = error_response(exc)
        if response is None:  # a bug, or the client went away (ClientDisconnect)
            raise
        return response
    return Response(answer.model_dump_json(), media_type="application/json")


@router.post("/predict", response_model=PredictOut, openapi_extra=PREDICT_BODY)
async def predict_arrangement(request: Request, credentials: Credentials) -> Response:
    """A pose per target object not observed, for the user whose examples are given (stored or
    inline scenes, or a participant's stored arrangements). Objects may have any names: unknown
    words are approximated and listed in `approximated`. Body: `PredictIn` (see the request schema)."""
    return await serve_predict(request)


class PredictFastPath:
    """Serves POST /predict before FastAPI's routing, dependency and response machinery, which
    cost a third of a prediction's CPU (docs/benchmarks.md). Same handler as the route above,
    which stays declared for the OpenAPI schema; middleware outside this one (the body size cap,
    CORS) still applies."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != "/predict" or scope["method"] != "POST":
            return await self.app(scope, receive, send)
        try:
            response = await serve_predict(Request(scope, receive))
        except ClientDisconnect:  # the client went away before sending its body: nobody to answer
            return
        await response(scope, receive, send)


@router.get("/api/studies/{study}/models")
def list_models(study: StudyName, session: SessionDep, key: StudyResearcherDep) -> list[ModelVersionOut]:
    return [version_out(v) for v in model_registry.versions(session, crud.get_study(session, study))]


@router.post("/api/studies/{study}/models/{version}/activate")
def activate_model(
    study: StudyName, version: ModelVersionNumber, session: SessionDep, key: StudyResearcherDep
) -> ModelVersionOut:
    with writing(session):
        row = model_registry.activate_version(session, crud.get_study(session, study), version)
        crud.audit(session, key.name, "activate_model", f"{study} v{version}")
    return version_out(row)


@router.get("/api/studies/{study}/models/{version}/user-space")
def model_user_space(
    study: StudyName,
    version: ModelVersionNumber,
    session: SessionDep,
    key: StudyResearcherDep,
    settings: SettingsDep,
    request: Request,
) -> UserSpaceOut:
    """A NeatNet version's 2-d user space: a point per participant, with the truth sidecar's labels."""
    row = crud.get_study(session, study)
    return user_space_of(
        session, row, model_registry.get_version(session, row, version), request.app.state.models, settings.data_dir
    )
