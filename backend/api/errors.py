"""Domain errors to HTTP answers, in one place: `{"detail": ..., "error": kind}`."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from .. import errors as e
from ..vision import DegenerateTaps
from .security import bearer_token
from .station import COMMANDS

log = logging.getLogger("uw3hil.backend.api")
UNPARSABLE_BODY = "There was an error parsing the body"  # FastAPI's 400 detail

# (exception, status, kind); the first match wins, so subclasses come first.
ERRORS: tuple[tuple[type[Exception], int, str], ...] = (
    (e.Unauthorized, 401, "unauthorized"),
    (e.Forbidden, 403, "forbidden"),
    (e.NotInControl, 409, "not_in_control"),
    (e.WrongMode, 409, "wrong_mode"),
    (e.StalePlan, 409, "stale_plan"),
    (e.StaleView, 409, "stale_view"),
    (e.NotReady, 409, "not_ready"),
    (e.NotFound, 404, "not_found"),
    (e.PathCollision, 422, "collision"),
    (e.Unreachable, 422, "unreachable"),
    (DegenerateTaps, 422, "degenerate_taps"),
    (e.BusFault, 503, "bus_fault"),
    (e.AuditUnavailable, 503, "audit_unavailable"),
    (ValueError, 422, "invalid"),
)


def classify(exc: Exception) -> tuple[int, str]:
    for kind, status, name in ERRORS:
        if isinstance(exc, kind):
            return status, name
    return 500, "internal"


def error_kind(exc: Exception) -> str:
    return classify(exc)[1]


def describe_validation(errors: Iterable[Mapping[str, Any]]) -> str:
    """Pydantic's errors as one line: each field's dotted path and what is wrong with it."""
    parts = []
    for error in errors:
        if error.get("type") == "json_invalid":
            reason = (error.get("ctx") or {}).get("error", "")
            parts.append(f"the body is not valid JSON ({reason}); send a JSON object")
            continue
        loc = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "body"
        parts.append(f"{loc}: {error.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def problem(
    status: int, kind: str, detail: str, headers: dict[str, str] | None = None, **fields: Any
) -> JSONResponse:
    body = {"detail": detail, "error": kind, **fields}
    return JSONResponse(body, status_code=status, headers=headers)


def extras(exc: Exception) -> dict[str, Any]:
    """What an answer carries beyond its detail: a refused path's solids and where; the
    taps to place again."""
    if isinstance(exc, e.PathCollision):
        return {"collision": exc.collision}
    if isinstance(exc, DegenerateTaps) and exc.redo:
        return {"redo": [{"camera": side, "tap": key} for side, key in exc.redo]}
    return {}


def install(app: FastAPI) -> None:
    async def on_domain_error(request: Request, exc: Exception) -> JSONResponse:
        status, kind = classify(exc)
        if status == 401:
            station = request.app.state.station
            if request.method != "GET":  # a command attempt without credentials
                command = f"{request.method} {request.url.path}"
                station.audit.record_unauthenticated("rest", command, str(exc))
            return problem(status, kind, str(exc), {"WWW-Authenticate": "Bearer"})
        if status == 500:
            log.exception("unexpected error on %s %s", request.method, request.url.path)
            return problem(500, kind, "internal error; it has been logged")
        return problem(status, kind, str(exc), **extras(exc))

    async def refuse_request(request: Request, detail: str) -> JSONResponse:
        """A request the API could not take as sent. FastAPI reads it before the route's
        dependencies run, so the token is checked here: a caller without one hears 401
        and nothing about the body; a known caller's refused command is audited."""
        station = request.app.state.station
        try:
            who = station.authenticate(bearer_token(request.headers.get("authorization")))
        except e.Unauthorized as exc:
            return await on_domain_error(request, exc)
        command = getattr(request.scope.get("route"), "name", None)
        if command in COMMANDS:
            station.audit.record(who, "rest", command, None, "refused", detail)
        return problem(422, "invalid", detail)

    async def on_validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return await refuse_request(request, describe_validation(exc.errors()))

    async def on_http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and exc.detail == UNPARSABLE_BODY:
            # FastAPI's answer to a body that is not even text (bytes that are not UTF-8).
            return await refuse_request(request, "the body is not UTF-8 JSON; send a JSON object")
        kinds = {404: "not_found", 405: "method_not_allowed"}
        kind = kinds.get(exc.status_code, "http")
        # Keep the exception's own headers; a 405 says which methods are allowed (the
        # page's static files, which raise it without saying, take GET and HEAD).
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            headers.setdefault("Allow", "GET, HEAD")
        return problem(exc.status_code, kind, str(exc.detail), headers)

    app.add_exception_handler(e.BackendError, on_domain_error)
    app.add_exception_handler(ValueError, on_domain_error)
    app.add_exception_handler(RequestValidationError, on_validation_error)
    app.add_exception_handler(StarletteHTTPException, on_http_error)
