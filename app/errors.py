"""One mapping from the errors the cockpit raises to HTTP status, and the shape of every error body.

The library raises :class:`kinematics.errors.CockpitError` subclasses for bad input; the app adds
:class:`NotFound` (a referenced id or name that does not exist) and :class:`Conflict` (a request that does not fit
the state of what it names). ``status_of`` is the only place that turns any of them into a status:

=====================  ======  =====================================================================
error                  status  body
=====================  ======  =====================================================================
``NotFound``           404     ``{"detail": "no dataset 'x'"}``
``Conflict``           409     ``{"detail": "calibration x is done: nothing to cancel"}``
``TooLarge``           413     ``{"detail": "big.csv: upload larger than 32 MiB"}``
``DiskFull``           507     ``{"detail": "…: the disk holding the store is full: …"}``
``StoreError``         503     ``{"detail": "…: the store is damaged / read-only: …"}``
any ``CockpitError``   422     ``{"detail": "meas.csv:14: …"}`` (the library's message: file, line, problem)
request validation     422     ``{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}``
=====================  ======  =====================================================================

No body ever carries a traceback or an exception's repr: an unexpected error is a 500 with a fixed sentence.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from kinematics.errors import CockpitError


class NotFound(CockpitError):
    """A referenced id or name that does not exist."""


class Conflict(CockpitError):
    """A request that does not fit the state of what it names (a finished job, a headless server)."""


class TooLarge(CockpitError):
    """An upload over the server's size limit."""


class StoreError(CockpitError):
    """The store cannot be used: damaged, read-only (app/store.py says which, and what to do)."""


class DiskFull(StoreError):
    """The disk holding the store is full."""


STATUS: tuple[tuple[type[Exception], int], ...] = ((NotFound, 404), (Conflict, 409), (TooLarge, 413),
                                                   (DiskFull, 507), (StoreError, 503), (CockpitError, 422))


def status_of(exc: Exception) -> int:
    """The HTTP status of an error the cockpit raised (500 for anything else)."""
    for cls, status in STATUS:
        if isinstance(exc, cls):
            return status
    return 500


def public_message(exc: BaseException) -> str:
    """What a user may read of an error: the library's own message, never a traceback or a repr."""
    if isinstance(exc, CockpitError):
        return str(exc) or type(exc).__doc__ or "error"
    return "internal error: the server could not complete the request (see the server's log)"


def job_message(exc: BaseException) -> str:
    """A failed job's ``error`` and ``message``: the library's sentence (its own errors and its plain argument
    checks, ``ValueError``), else the fixed internal-error sentence."""
    if isinstance(exc, ValueError) and not isinstance(exc, CockpitError):
        return str(exc)
    return public_message(exc)


class ErrorBody(BaseModel):
    """Every error but request validation: one sentence saying what is wrong."""

    detail: str


class ValidationIssue(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ValidationBody(BaseModel):
    """422: a request that does not validate (a list of issues), or a file the library refused (its message)."""

    detail: list[ValidationIssue] | str


Responses = dict[int | str, dict[str, Any]]


def _error(status: int, text: str) -> dict[str, Any]:
    model = ValidationBody if status == 422 else ErrorBody
    return {"model": model, "description": text}


ERRORS: Responses = {400: _error(400, "a Host this server is not bound to (DNS rebinding)"),
                     401: _error(401, "missing or wrong token"),
                     403: _error(403, "a state-changing request from another site (Origin)"),
                     404: _error(404, "no such resource"), 422: _error(422, "invalid request or input the library refused"),
                     503: _error(503, "the store is damaged or read-only"),
                     507: _error(507, "the disk holding the store is full")}
"""Error responses every API route documents (routes add 400/409/413 where they can give them)."""
CONFLICT: Responses = {409: _error(409, "the request does not fit the state of what it names")}
TOO_LARGE: Responses = {413: _error(413, "upload larger than the server's limit")}


def install(app: FastAPI) -> None:
    """Register the handlers that give every error its documented shape."""

    @app.exception_handler(CockpitError)
    async def cockpit_error(_: Request, exc: CockpitError) -> JSONResponse:
        return JSONResponse({"detail": public_message(exc)}, status_code=status_of(exc))

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        issues = [{"loc": [x if isinstance(x, int) else str(x) for x in e.get("loc", ())],
                   "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))} for e in exc.errors()]
        return JSONResponse({"detail": issues}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(Exception)
    async def unexpected(_: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": public_message(exc)}, status_code=500)
