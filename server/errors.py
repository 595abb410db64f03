"""Error responses of the API, one shape per kind and all of them in the OpenAPI.

- 422 (bad input) always has FastAPI's validation shape, ``{"detail": [{"loc", "msg", "type"}]}``,
  whether pydantic or our own checks found it, so a client reads one format and the field is named
  in ``loc`` (``["body", "scenario", "run", "duration_s"]``).
- Every other error is ``{"detail": "<message>"}`` (:class:`ErrorBody`).
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel

__all__ = ["AUTH_ERRORS", "ErrorBody", "errors", "invalid", "invalid_many", "validation_error_response"]


class ErrorBody(BaseModel):
    detail: str


_WHAT = {
    401: "missing, unknown, revoked or expired bearer token",
    403: "the token's role is not enough",
    404: "no such resource",
    409: "conflicts with the resource's state",
    413: "the request body is larger than 1 MiB (server.guard)",
    429: "too many refused tokens or sign-ins (from this address, or for this account); wait Retry-After seconds "
    "(a valid token is never throttled)",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: the listed error codes, documented with :class:`ErrorBody`."""
    return {c: {"model": ErrorBody, "description": _WHAT[c]} for c in codes}


AUTH_ERRORS = errors(401, 403, 413, 429)  # what server.guard and the token check can answer anywhere


def invalid(field: str | None, message: str, where: str = "body") -> HTTPException:
    """A 422 naming ``field`` (a dotted path, ``"limits.torque_max_nm"``) in FastAPI's
    validation shape."""
    return invalid_many([((where, *(field.split(".") if field else ())), message)])


def invalid_many(problems: list[tuple[tuple[str | int, ...], str]]) -> HTTPException:
    """A 422 with one entry per (location, message)."""
    return HTTPException(422, [{"loc": list(loc), "msg": msg, "type": "value_error"} for loc, msg in problems])


def _echo(v: Any) -> Any:
    """The refused input as JSON can carry it: NaN and ±infinity as the strings "NaN",
    "Infinity", "-Infinity" (JSON has no such numbers; echoing them raw made the 422 a 500)."""
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if v != v else ("Infinity" if v > 0 else "-Infinity")
    if isinstance(v, dict):
        return {str(k): _echo(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_echo(x) for x in v]
    return v if v is None or isinstance(v, str | int | float | bool) else str(v)


def validation_error_response(_: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 for a request that failed validation, with the refused input echoed safely."""
    assert isinstance(exc, RequestValidationError)
    return JSONResponse(status_code=422, content={"detail": _echo(list(exc.errors()))})
