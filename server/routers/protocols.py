"""/protocols: a study's protocol as a plan the service runs (server.protocols), its state, its
blocks with their runs, and the summary (tremor-power reduction per condition against the off
blocks). Conditions of a blinded protocol are hidden from viewers and operators until it ends;
an admin can unblind early (audited)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import StreamingResponse
from sqlmodel import Session, col, select

from db.models import Protocol, ProtocolBlockPublic, ProtocolCreate, ProtocolPublic, ProtocolState, Run, RunPublic
from server.auth import Principal, role_at_least
from server.deps import Admin, DbSession, Operator, PathId, QueryId, Viewer
from server.errors import errors
from server.mat_export import write_protocol_mat
from server.protocols import ProtocolError, ProtocolExecutor
from server.streaming import file_blocks, streamed_chunks

__all__ = ["blinded_for", "protocol_public", "redact_run", "router"]

router = APIRouter(prefix="/protocols", tags=["protocols"])


async def get_executor(request: Request) -> ProtocolExecutor:
    ex: ProtocolExecutor = request.app.state.protocols
    return ex


Executor = Annotated[ProtocolExecutor, Depends(get_executor)]


def blinded_for(p: Protocol, who: Principal) -> bool:
    """Conditions are hidden from ``who`` now: a blind protocol not yet ended nor unblinded, and
    ``who`` is not an admin."""
    return bool(p.blind) and not ProtocolState(p.state).ended and p.unblinded_by is None and not role_at_least(who.role, "admin")


def protocol_public(p: Protocol, who: Principal, prompt: str | None = None, rest_until: float | None = None) -> ProtocolPublic:
    hide = blinded_for(p, who)
    assert p.id is not None
    blocks = [
        ProtocolBlockPublic(
            index=int(b["index"]),
            condition="blinded" if hide else str(b["condition"]),
            duration_s=float(b["duration_s"]),
            run_id=b.get("run_id"),
            state=str(b["state"]),
            metrics=None if hide else b.get("metrics"),
        )
        for b in p.blocks
    ]
    return ProtocolPublic(
        id=p.id,
        session_id=p.session_id,
        state=ProtocolState(p.state),
        blind=p.blind,
        blinded=hide,
        seed=p.seed,
        rest_s=float(p.plan.get("rest_s", 0.0)),
        next_block=p.next_block,
        blocks=blocks,
        prompt=prompt,
        rest_until_epoch=rest_until,
        summary=None if hide else p.summary,
        reason=p.reason,
        created_by=p.created_by,
        created_at=p.created_at,
        started_at=p.started_at,
        ended_at=p.ended_at,
        unblinded_by=p.unblinded_by,
    )


@router.post("", response_model=ProtocolPublic, status_code=201)
def create_protocol(body: ProtocolCreate, ex: Executor, who: Operator) -> ProtocolPublic:
    """A protocol (state created): its blocks in the order they will run — drawn from
    ``randomize.seed`` by permuted blocks when given, as listed otherwise. ``POST
    /protocols/{id}/start`` runs it."""
    return protocol_public(ex.create(body, by=who.name), who)


@router.get("", response_model=list[ProtocolPublic])
def list_protocols(db: DbSession, who: Viewer, session_id: QueryId = None) -> list[ProtocolPublic]:
    q = select(Protocol).order_by(col(Protocol.id))
    if session_id is not None:
        q = q.where(Protocol.session_id == session_id)
    return [protocol_public(p, who) for p in db.exec(q).all()]


@router.get("/{protocol_id}", response_model=ProtocolPublic, responses=errors(404))
def get_protocol(protocol_id: PathId, ex: Executor, who: Viewer) -> ProtocolPublic:
    """State, blocks (``condition`` is "blinded" while hidden from you), the operator's prompt
    and the rest's end while running, and the summary (null while blinded)."""
    try:
        p, prompt, rest = ex.status(protocol_id)
    except LookupError:
        raise HTTPException(404, f"no protocol {protocol_id}") from None
    return protocol_public(p, who, prompt, rest)


@router.post("/{protocol_id}/unblind", response_model=ProtocolPublic, responses=errors(404))
def unblind(protocol_id: PathId, request: Request, ex: Executor, who: Admin) -> ProtocolPublic:
    """Show the conditions to everyone before the protocol ends (admins; audited)."""
    request.state.audit_detail = f"protocol {protocol_id} unblinded by {who.name!r}"
    try:
        return protocol_public(ex.unblind(protocol_id, by=who.name), who)
    except LookupError:
        raise HTTPException(404, f"no protocol {protocol_id}") from None


@router.post("/{protocol_id}/{command}", response_model=ProtocolPublic, responses=errors(404, 409))
def command(
    protocol_id: PathId, command: Literal["start", "pause", "resume", "abort"], ex: Executor, who: Operator
) -> ProtocolPublic:
    """start (created → running); pause (the block under way is stopped and run again on
    resume); resume (paused, awaiting_operator — the prompt answered —, or interrupted after a
    restart; refused while the E-STOP is latched); abort. A refusal is a 409 saying why."""
    try:
        ex.command(protocol_id, command, by=who.name)
        p, prompt, rest = ex.status(protocol_id)
    except LookupError:
        raise HTTPException(404, f"no protocol {protocol_id}") from None
    except ProtocolError as err:
        raise HTTPException(409, str(err)) from None
    return protocol_public(p, who, prompt, rest)


@router.get(
    "/{protocol_id}/export",
    response_model=None,
    responses={**errors(404, 409), 200: {"content": {"application/x-matlab-data": {}}, "description": "the protocol"}},
)
def export(
    protocol_id: PathId,
    request: Request,
    ex: Executor,
    who: Viewer,
    format: Annotated[str, Query(pattern="^mat$", description="mat: a MATLAB MAT-file")] = "mat",
) -> StreamingResponse:
    """The protocol and every block's run as a MAT-file (server.mat_export): ``protocol``, one
    ``block_N`` struct per block with its condition, metrics and channels, ``units``. Refused
    (409) while the conditions are blinded for the caller."""
    try:
        p, _, _ = ex.status(protocol_id)
    except LookupError:
        raise HTTPException(404, f"no protocol {protocol_id}") from None
    if blinded_for(p, who):
        raise HTTPException(409, "the protocol is blinded until it ends: its export would show the conditions")
    public = protocol_public(p, who).model_dump(mode="json")
    with Session(request.app.state.db) as s:
        runs = {b["run_id"]: s.get(Run, b["run_id"]) for b in p.blocks if b.get("run_id") is not None}
        rows = {k: RunPublic.model_validate(r).model_dump(mode="json") for k, r in runs.items() if r is not None}
    db = request.app.state.db
    blocks: list[tuple[dict[str, Any], dict[str, Any] | None, Iterable[np.ndarray]]] = [
        (b, rows.get(b.get("run_id")), streamed_chunks(db, b["run_id"]) if b.get("run_id") in rows else iter(()))
        for b in public["blocks"]
    ]
    return StreamingResponse(
        file_blocks(lambda f: write_protocol_mat(f, public, blocks)),
        media_type="application/x-matlab-data",
        headers={"Content-Disposition": f'attachment; filename="protocol-{protocol_id}.mat"'},
    )


def redact_run(scenario: dict[str, Any]) -> dict[str, Any]:
    """A blinded block's scenario as others see it: the controller (the condition) removed."""
    return {k: v for k, v in scenario.items() if k != "controller"} | {"controller": {"blinded": True}}
