"""FastAPI dependencies: the database session and the caller's role, injected per request
(no module-level engine: both come from ``app.state``, set up by the app factory)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlmodel import Session

from server.auth import Principal, lookup, role_at_least
from server.supervisor import RunSupervisor

__all__ = ["Admin", "DbSession", "Operator", "Viewer", "get_db", "get_supervisor", "require"]


def get_db(request: Request) -> Iterator[Session]:
    with Session(request.app.state.db) as s:
        yield s


DbSession = Annotated[Session, Depends(get_db)]


def get_supervisor(request: Request) -> RunSupervisor:
    sup: RunSupervisor = request.app.state.supervisor
    return sup


def require(role: str) -> Callable[[Request], Principal]:
    def dep(request: Request) -> Principal:
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not token:
            raise HTTPException(
                401, "missing bearer token (Authorization: Bearer <token>)", headers={"WWW-Authenticate": "Bearer"}
            )
        who = lookup(request.app.state.db, token.strip())
        if who is None:
            raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
        request.state.principal = who  # known even when refused: the audit log names the caller
        if not role_at_least(who.role, role):
            raise HTTPException(403, f"this needs the {role} role; your token has {who.role}")
        return who

    return dep


Viewer = Annotated[Principal, Depends(require("viewer"))]
Operator = Annotated[Principal, Depends(require("operator"))]
Admin = Annotated[Principal, Depends(require("admin"))]
