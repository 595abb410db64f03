"""Error responses of the API, one shape per kind and all of them in the OpenAPI.

- 422 (bad input) always has FastAPI's validation shape, ``{"detail": [{"loc", "msg", "type"}]}``,
  whether pydantic or our own checks found it, so a client reads one format and the field is named
  in ``loc`` (``["body", "scenario", "run", "duration_s"]``).
- Every other error is ``{"detail": "<message>"}`` (:class:`ErrorBody`).
"""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException
from pydantic import BaseModel

__all__ = ["AUTH_ERRORS", "ErrorBody", "errors", "invalid", "invalid_many"]


class ErrorBody(BaseModel):
    detail: str


_WHAT = {
    401: "missing, unknown or revoked bearer token",
    403: "the token's role is not enough",
    404: "no such resource",
    409: "conflicts with the resource's state",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: the listed error codes, documented with :class:`ErrorBody`."""
    return {c: {"model": ErrorBody, "description": _WHAT[c]} for c in codes}


AUTH_ERRORS = errors(401, 403)


def invalid(field: str | None, message: str, where: str = "body") -> HTTPException:
    """A 422 naming ``field`` (a dotted path, ``"limits.torque_max_nm"``) in FastAPI's
    validation shape."""
    return invalid_many([((where, *(field.split(".") if field else ())), message)])


def invalid_many(problems: list[tuple[tuple[str | int, ...], str]]) -> HTTPException:
    """A 422 with one entry per (location, message)."""
    return HTTPException(422, [{"loc": list(loc), "msg": msg, "type": "value_error"} for loc, msg in problems])
