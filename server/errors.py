"""Errors as HTTP answers: one mapping from what the service layer raises to the response, used by
the app's exception handlers and by the /predict fast path (server/api/predict.py)."""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping, Sequence

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy.exc import DataError, IntegrityError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from server import crud
from server.model_registry import CheckpointRefused

log = logging.getLogger("tidysim")


# A 422 names at most this many errors, with how many there were in all: a request must never
# cost more to answer than it cost to send (22,000 unknown keys were answered with 2 MB).
MAX_ERRORS = 10


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorOut(BaseModel):
    detail: str | list[ErrorItem] = Field(
        description=f"a sentence, or for 422 the fields that were refused (the first {MAX_ERRORS})"
    )
    errors: int | None = Field(None, description="422: how many errors the request had in all")


# Every route may answer with these (auth dependencies, the handlers below, the body cap, the
# enrolment limit); documented app-wide so the OpenAPI schema tells clients their shape.
ERROR_RESPONSES: dict[int | str, dict] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        400: "the body could not be parsed (not JSON)",
        401: "missing, unknown or revoked credentials",
        403: "a study-scoped researcher key on an admin-only route",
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


def _error(code: int, detail: object, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": redact(detail)}, status_code=code, headers=headers)


def invalid(errors: Sequence[Mapping], total: int | None = None) -> JSONResponse:
    """The one 422 answer of every route: the first MAX_ERRORS errors and how many in all.
    Where and what only, never the input itself: it may be NaN (not JSON) or a secret."""
    shown = [{"loc": list(e["loc"]), "msg": _short(e["msg"]), "type": e["type"]} for e in errors[:MAX_ERRORS]]
    return JSONResponse({"detail": redact(shown), "errors": len(errors) if total is None else total}, status_code=422)


def _short(msg: str) -> str:
    return msg if len(msg) <= 500 else msg[:500] + "..."


def _validation(exc: RequestValidationError) -> JSONResponse:
    return invalid(exc.errors())


def _out_of_range(exc: Exception) -> JSONResponse:
    # The database refused a value the request schema let through (an integer beyond the
    # column's range: NumericValueOutOfRange on PostgreSQL, OverflowError from sqlite3).
    # That is the client's input, not an outage: 422, never 503 with "retry shortly".
    log.info("value refused by the database: %s", type(getattr(exc, "orig", None) or exc).__name__)
    return invalid([{"loc": ["body"], "msg": "a value is out of the range the database can store", "type": "value_error"}])


# An integrity error is the request's conflict with stored rows, not an outage. Its text carries
# the statement's parameters (other participants' ids): never echoed, only logged by class.
INTEGRITY_CONFLICT = (
    "this conflicts with stored data: a value that must be unique is already taken "
    "(e.g. an id or external id), or a record it refers to no longer exists"
)


def _integrity(exc: Exception) -> JSONResponse:
    log.info("integrity conflict: %s", type(getattr(exc, "orig", None) or exc).__name__)
    return _error(status.HTTP_409_CONFLICT, INTEGRITY_CONFLICT)


def _database_down(exc: Exception) -> JSONResponse:
    # PoolTimeout: every pooled connection stayed busy for pool_timeout seconds (overload);
    # like an outage it is temporary, and the client should retry: 503, not 500.
    log.warning("database error: %s", type(getattr(exc, "orig", None) or exc).__name__)
    return JSONResponse(
        {"detail": "the database is unavailable; your work is safe in the browser, please retry shortly"},
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        headers={"Retry-After": "2"},
    )


# Most specific first. Only a database that cannot be reached or is overloaded (connection
# errors, locks, pool timeouts) is a 503; any other driver error is a bug: a plain 500.
RENDERERS: list[tuple[tuple[type[Exception], ...], Callable]] = [
    ((RequestValidationError,), _validation),
    ((crud.Unauthorised,), lambda exc: _error(401, str(exc), {"WWW-Authenticate": "Bearer"})),
    ((crud.Forbidden,), lambda exc: _error(status.HTTP_403_FORBIDDEN, str(exc))),
    ((crud.NotFound,), lambda exc: _error(status.HTTP_404_NOT_FOUND, str(exc))),
    ((crud.Conflict, CheckpointRefused), lambda exc: _error(status.HTTP_409_CONFLICT, str(exc))),
    ((crud.InvalidInput,), lambda exc: invalid([{"loc": list(exc.loc), "msg": exc.msg, "type": "value_error"}])),
    ((DataError, OverflowError), _out_of_range),
    ((IntegrityError,), _integrity),
    ((PoolTimeout, OperationalError, InterfaceError), _database_down),
]


def error_response(exc: Exception) -> JSONResponse | None:
    """The answer to an error a route may raise; None for anything else (a bug: a 500)."""
    for kinds, render in RENDERERS:
        if isinstance(exc, kinds):
            return render(exc)
    return None


def add_error_handlers(app: FastAPI) -> None:
    async def handle(_: Request, exc: Exception) -> JSONResponse:
        response = error_response(exc)
        assert response is not None  # registered for the kinds above only
        return response

    for kinds, _ in RENDERERS:
        for kind in kinds:
            app.add_exception_handler(kind, handle)
