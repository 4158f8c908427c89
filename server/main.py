"""The FastAPI application: routes, error mapping, request size cap, CORS."""

from __future__ import annotations

import logging
import re

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy import text
from sqlalchemy.exc import DataError, DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server import crud
from server.api import participant, predict, rating, research
from server.config import Settings, get_settings
from server.db import ensure_schema, session_factory
from server.model_registry import CheckpointRefused, LoadedModels
from server.ratelimit import SlidingWindowLimiter

log = logging.getLogger("tidysim")


class BodySizeLimit:
    """Refuse request bodies over `max_bytes` with 413, whether announced by Content-Length or
    streamed in chunks, before any handler sees them. The body is read here (it is small by
    definition) and replayed to the app: an error raised while the app itself reads would be
    turned into a 400 "error parsing the body" by FastAPI."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers", [])).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await self._too_large(send)
        body, more = bytearray(), True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > self.max_bytes:
                return await self._too_large(send)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()  # e.g. http.disconnect, for streaming responses

        await self.app(scope, replay, send)

    async def _too_large(self, send: Send) -> None:
        response = JSONResponse(
            {"detail": f"request body over the limit of {self.max_bytes} bytes"},
            status_code=status.HTTP_413_CONTENT_TOO_LARGE,
            headers={"Connection": "close"},  # the rest of the body is not read
        )
        await response({"type": "http"}, None, send)  # type: ignore[arg-type]


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorOut(BaseModel):
    detail: str | list[ErrorItem] = Field(description="a sentence, or for 422 the fields that were refused")


# Every route may answer with these (auth dependencies, the handlers below, the body cap, the
# enrolment limit); documented app-wide so the OpenAPI schema tells clients their shape.
ERROR_RESPONSES: dict[int | str, dict] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        400: "the body could not be parsed (not JSON)",
        401: "missing, unknown or revoked credentials",
        404: "no such study, scene or participant",
        409: "conflicts with the stored state (e.g. already submitted or finished)",
        413: "request body over the size cap",
        422: "invalid input; `detail` names the fields",
        429: "rate limited; see Retry-After",
        503: "the database is unavailable; retry after Retry-After seconds",
    }.items()
}


# A secret pasted into the wrong place (a field name, an object id, a study name) must not be
# echoed back: error messages end up in browser consoles, proxies' logs and bug reports.
_SECRET = re.compile(r"\b(ts[pkr])_[A-Za-z0-9_-]{16,}")


def redact(value: object) -> object:
    if isinstance(value, str):
        return _SECRET.sub(r"\1_<redacted>", value)
    if isinstance(value, list):
        return [redact(v) for v in value]
    if isinstance(value, dict):
        return {k: redact(v) for k, v in value.items()}
    return value


def _error(code: int, detail: object) -> JSONResponse:
    return JSONResponse({"detail": redact(detail)}, status_code=code)


def add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        # Echo where and what, never the input itself: it may be NaN (not JSON) or a secret.
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        return _error(422, errors)

    @app.exception_handler(crud.NotFound)
    async def _not_found(_: Request, exc: crud.NotFound) -> JSONResponse:
        return _error(status.HTTP_404_NOT_FOUND, str(exc))

    @app.exception_handler(crud.Conflict)
    async def _conflict(_: Request, exc: crud.Conflict) -> JSONResponse:
        return _error(status.HTTP_409_CONFLICT, str(exc))

    @app.exception_handler(CheckpointRefused)
    async def _refused(_: Request, exc: CheckpointRefused) -> JSONResponse:
        return _error(status.HTTP_409_CONFLICT, str(exc))

    @app.exception_handler(crud.InvalidInput)
    async def _invalid(_: Request, exc: crud.InvalidInput) -> JSONResponse:
        return _error(422, [{"loc": list(exc.loc), "msg": exc.msg, "type": "value_error"}])

    @app.exception_handler(DataError)
    @app.exception_handler(OverflowError)
    async def _out_of_range(_: Request, exc: Exception) -> JSONResponse:
        # The database refused a value the request schema let through (an integer beyond the
        # column's range: NumericValueOutOfRange on PostgreSQL, OverflowError from sqlite3).
        # That is the client's input, not an outage: 422, never 503 with "retry shortly".
        log.info("value refused by the database: %s", type(getattr(exc, "orig", None) or exc).__name__)
        return _error(422, [{"loc": ["body"], "msg": "a value is out of the range the database can store", "type": "value_error"}])

    @app.exception_handler(PoolTimeout)
    @app.exception_handler(OperationalError)
    @app.exception_handler(DBAPIError)
    async def _database_down(_: Request, exc: Exception) -> JSONResponse:
        # PoolTimeout: every pooled connection stayed busy for pool_timeout seconds (overload);
        # like an outage it is temporary, and the client should retry: 503, not 500.
        orig = getattr(exc, "orig", None)
        log.warning("database error: %s", type(orig or exc).__name__)
        return JSONResponse(
            {"detail": "the database is unavailable; your work is safe in the browser, please retry shortly"},
            status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
            headers={"Retry-After": "2"},
        )


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    ensure_schema(settings)
    app = FastAPI(
        title="TidySim",
        version="0.1.0",
        description="Collect tidying preferences in the browser; export datasets; serve personalised arrangements.",
        responses=ERROR_RESPONSES,
    )
    app.state.settings = settings
    app.state.sessions = session_factory(settings)
    app.state.enrol_limiter = SlidingWindowLimiter(settings.enrol_rate_per_minute)
    app.state.models = LoadedModels()
    add_error_handlers(app)
    app.include_router(participant.router)
    app.include_router(research.router)
    app.include_router(predict.router)
    app.include_router(rating.router)
    try:  # the participant landing pages (server/ui) are optional for API-only deployments
        from server.ui import pages
    except ImportError:
        pass
    else:
        app.include_router(pages.router)

    @app.get("/healthz", tags=["ops"])
    def healthz() -> dict[str, str]:
        with app.state.sessions() as session:
            session.execute(text("SELECT 1"))
        return {"status": "ok"}

    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"], allow_headers=["*"])
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    return app
