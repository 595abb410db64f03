"""FastAPI dependencies: the database session and the caller's role, injected per request
(no module-level engine: both come from ``app.state``, set up by the app factory)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session

from db.models import MAX_ID
from server.auth import Principal, PrincipalCache, hash_token, lookup_sha256, role_at_least
from server.passwords import Passwords as PasswordHasher_
from server.supervisor import RunSupervisor

__all__ = [
    "Admin",
    "DbSession",
    "Operator",
    "OperatorOnLoop",
    "Passwords",
    "PathId",
    "Principals",
    "QueryId",
    "Viewer",
    "add_unique",
    "get_db",
    "get_supervisor",
    "require",
]


def get_db(request: Request) -> Iterator[Session]:
    with Session(request.app.state.db) as s:
        yield s


DbSession = Annotated[Session, Depends(get_db)]
# a resource id in the path or a query (db.models.MAX_ID: ids beyond it are a 422)
PathId = Annotated[int, Path(ge=1, le=MAX_ID)]
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ID)]


async def get_supervisor(request: Request) -> RunSupervisor:  # async: no worker-thread hop for a lookup
    sup: RunSupervisor = request.app.state.supervisor
    return sup


async def get_principals(request: Request) -> PrincipalCache:
    cache: PrincipalCache = request.app.state.principals
    return cache


Principals = Annotated[PrincipalCache, Depends(get_principals)]


async def get_passwords(request: Request) -> PasswordHasher_:
    p: PasswordHasher_ = request.app.state.passwords
    return p


Passwords = Annotated[PasswordHasher_, Depends(get_passwords)]

_bearer = HTTPBearer(auto_error=False, description="an API token: Authorization: Bearer <token>")


def _authorize(request: Request, cred: HTTPAuthorizationCredentials | None, role: str, *, cached: bool = False) -> Principal:
    """The caller's principal, checked against ``role``. Every successful lookup is remembered in
    ``app.state.principals``; only ``cached=True`` (the e-stop) answers from there."""
    if cred is None or not cred.credentials.strip():
        raise HTTPException(401, "missing bearer token (Authorization: Bearer <token>)", headers={"WWW-Authenticate": "Bearer"})
    digest = hash_token(cred.credentials.strip())
    cache: PrincipalCache = request.app.state.principals
    who = cache.get(digest) if cached else None
    if who is None:
        who = lookup_sha256(request.app.state.db, digest)
        if who is None:
            raise HTTPException(401, "unknown, revoked or expired token", headers={"WWW-Authenticate": "Bearer"})
        cache.put(digest, who)
    request.state.principal = who  # known even when refused: the audit log names the caller
    if not role_at_least(who.role, role):
        raise HTTPException(403, f"this needs the {role} role; your token has {who.role}")
    return who


def require(role: str) -> Callable[..., Principal]:
    def dep(request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> Principal:
        return _authorize(request, cred, role)

    return dep


def require_on_loop(role: str) -> Callable[..., Any]:
    """The same check for the e-stop: on the event loop itself, without the hop to a worker
    thread that a plain dependency costs (FastAPI runs those in its thread pool), and from the
    tokens authorized lately (:class:`server.auth.PrincipalCache`) before the database: on a
    loaded machine both cost tens of milliseconds (docs/dashboard.md)."""

    async def dep(request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> Principal:
        return _authorize(request, cred, role, cached=True)

    return dep


Viewer = Annotated[Principal, Depends(require("viewer"))]
Operator = Annotated[Principal, Depends(require("operator"))]
Admin = Annotated[Principal, Depends(require("admin"))]
OperatorOnLoop = Annotated[Principal, Depends(require_on_loop("operator"))]


def add_unique(db: Session, row: Any, conflict: str) -> None:
    """Insert ``row``; a unique-constraint violation is a 409 with ``conflict`` as the message."""
    db.add(row)
    try:
        db.commit()
    except IntegrityError:
        db.rollback()
        raise HTTPException(409, conflict) from None
    db.refresh(row)
