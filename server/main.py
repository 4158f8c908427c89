"""The FastAPI application: routes, request size cap, CORS (errors as answers: server/errors.py)."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import anyio.to_thread
from fastapi import FastAPI, status
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from model import embeddings
from server import crud
from server.api import (
    dashboard,
    keys,
    pages,  # the participant landing pages
    participant,
    predict,
    rating,
    research,
)
from server.api.research import STAGED_BODY, StagedBody
from server.config import Settings, get_settings
from server.db import ensure_schema, session_factory
from server.errors import ERROR_RESPONSES, add_error_handlers
from server.model_registry import LoadedModels, freeze_long_lived
from server.predict import PredictionService
from server.ratelimit import DatabaseLimiter, PublicLimit

IMPORT_PATH = re.compile(r"^/api/studies/([^/]+)/import$")


def replaying(body: bytes, receive: Receive) -> Receive:
    """A receive that hands the app `body` as the whole request once, then the client's own
    messages (e.g. http.disconnect, for streaming responses)."""
    replayed = False

    async def replay() -> Message:
        nonlocal replayed
        if not replayed:
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


class BodySizeLimit:
    """Refuse request bodies over `max_bytes` with 413, whether announced by Content-Length or
    streamed in chunks, before any handler sees them. The body is read here (it is small by
    definition) and replayed to the app: an error raised while the app itself reads would be
    turned into a 400 "error parsing the body" by FastAPI.

    A dataset import (`POST /api/studies/{s}/import`) carrying a live researcher key allowed on
    that study may send up to `import_bytes`: the key is checked before the body is read, so
    nobody without one can make the server hold more than `max_bytes` of a request. An import's
    body is staged (a large one in a temporary file) and handed to its route in the scope
    (`STAGED_BODY`), not replayed."""

    def __init__(
        self, app: ASGIApp, max_bytes: int, import_bytes: int = 0, sessions: Callable[[], Session] | None = None
    ) -> None:
        self.app, self.max_bytes, self.import_bytes, self.sessions = app, max_bytes, import_bytes, sessions

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers", []))
        limit = await self._limit(scope, headers)
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            return await self._too_large(receive, send, limit)
        if IMPORT_PATH.match(scope["path"]) and scope["method"] == "POST":
            return await self._staged(scope, receive, send, limit)
        body, more = bytearray(), True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > limit:
                return await self._too_large(receive, send, limit)
        await self.app(scope, replaying(bytes(body), receive), send)

    async def _staged(self, scope: Scope, receive: Receive, send: Send, limit: int) -> None:
        """An import's body staged as it arrives (a large one in a temporary file), handed to the
        route in the scope; FastAPI itself reads an empty body."""
        with StagedBody() as staged:
            more = True
            while more:
                message = await receive()
                if message["type"] != "http.request":
                    return
                staged.write(message.get("body", b""))
                more = message.get("more_body", False)
                if staged.size > limit:
                    return await self._too_large(receive, send, limit)
            await self.app({**scope, STAGED_BODY: staged}, replaying(b"", receive), send)

    async def _limit(self, scope: Scope, headers: dict[bytes, bytes]) -> int:
        study = IMPORT_PATH.match(scope["path"])
        if not (self.import_bytes > self.max_bytes and scope["method"] == "POST" and study):
            return self.max_bytes
        scheme, _, secret = headers.get(b"authorization", b"").decode("latin-1").partition(" ")
        if scheme.lower() != "bearer" or not secret:
            return self.max_bytes
        allowed = await anyio.to_thread.run_sync(self._key_may_import, secret, study[1])
        return self.import_bytes if allowed else self.max_bytes

    def _key_may_import(self, secret: str, study: str) -> bool:
        """A live researcher key allowed on `study` (an admin key, or one scoped to it)."""
        assert self.sessions is not None
        try:
            with self.sessions() as session:
                key = crud.researcher_for_key(session, secret)
        except SQLAlchemyError:  # the route then answers the database's state (503)
            return False
        return key is not None and key.may(study)

    async def _too_large(self, receive: Receive, send: Send, limit: int) -> None:
        response = JSONResponse(
            {"detail": f"request body over the limit of {limit} bytes"},
            status_code=status.HTTP_413_CONTENT_TOO_LARGE,
            headers={"Connection": "close"},  # the rest of the body is not read
        )
        await response({"type": "http"}, receive, send)  # the answer reads nothing of the request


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
    app.state.enrol_limiter = DatabaseLimiter(app.state.sessions, settings.enrol_rate_per_minute)
    invalid_limiter = DatabaseLimiter(app.state.sessions, settings.invalid_rate_per_minute, scope="invalid")
    app.state.models = LoadedModels(app.state.sessions)  # versions registered on other hosts: from the database
    app.state.predictions = PredictionService(app.state.sessions, app.state.models)
    add_error_handlers(app)
    app.include_router(predict.router)  # first: routes are matched in order, and /predict is the hot path
    app.include_router(participant.router)
    app.include_router(research.router)
    app.include_router(rating.router)
    app.include_router(dashboard.router)
    app.include_router(keys.router)
    app.include_router(dashboard.pages)

    app.include_router(pages.router)

    @app.get("/healthz", tags=["ops"])
    def healthz() -> dict[str, str]:
        with app.state.sessions() as session:
            session.execute(text("SELECT 1"))
        return {"status": "ok", "host": settings.host_id}

    app.add_middleware(participant.SaveFastPath)
    app.add_middleware(predict.PredictFastPath)  # innermost: CORS and the body cap still apply
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"], allow_headers=["*"])
    app.add_middleware(
        BodySizeLimit, max_bytes=settings.max_body_bytes, import_bytes=settings.max_import_bytes, sessions=app.state.sessions
    )
    app.add_middleware(PublicLimit, enrol=app.state.enrol_limiter, invalid=invalid_limiter)  # outermost: before any body
    return app


def serving_app(settings: Settings | None = None) -> FastAPI:
    """The app of a serving process (`tidysim serve` and each of its workers): the word vectors
    configured from the settings, then what is alive once the app is built (imported modules) is
    exempt from the garbage collector's full passes (see `freeze_long_lived`)."""

    settings = settings or get_settings()
    embeddings.configure(settings.embeddings, Path(settings.data_dir) / "embeddings")
    app = create_app(settings)
    freeze_long_lived()
    return app
