"""/sessions/{id}/actuator-checks: the actuator check of a session before the active term is
armed (server.actuator_check)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from sqlmodel import col, select

from db.models import ActuatorCheck, ActuatorCheckCreate, ActuatorCheckPublic
from server.actuator_check import ActuatorCheckError, check_actuators
from server.deps import DbSession, Operator, PathId, Viewer
from server.errors import errors
from server.routers.sessions import session_row

router = APIRouter(prefix="/sessions", tags=["actuator checks"])


@router.post("/{session_id}/actuator-checks", response_model=ActuatorCheckPublic, status_code=201, responses=errors(404, 409))
def check(session_id: PathId, body: ActuatorCheckCreate, request: Request, db: DbSession, who: Operator) -> ActuatorCheck:
    """Check a run at rest with the exoskeleton on (passive or transparent, ended) against the
    subject's exo-off rest recording: the 3-12 Hz power ratio per DOF against ``max_ratio``.
    Stored whether it passes or not (``passed``, ``message`` says why); until the session's newest
    check has passed, a run with the active term is not armed. 409 when the runs cannot make a
    check (saying why)."""
    session_row(db, session_id)
    try:
        row = check_actuators(request.app.state.db, db, session_id, body.run_id, body.off_run_id, body.max_ratio, by=who.name)
    except ActuatorCheckError as err:
        raise HTTPException(409, str(err)) from None
    request.state.audit_detail = f"actuator check of session {session_id}: {'passed' if row.passed else 'failed'}: {row.message}"
    return row


@router.get("/{session_id}/actuator-checks", response_model=list[ActuatorCheckPublic], responses=errors(404))
def list_checks(session_id: PathId, db: DbSession, _: Viewer) -> list[ActuatorCheck]:
    session_row(db, session_id)
    q = select(ActuatorCheck).where(ActuatorCheck.session_id == session_id).order_by(col(ActuatorCheck.id))
    return list(db.exec(q).all())
