"""/sessions: a subject's visit."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlmodel import Session, col, select

from db.models import Session as LabSession
from db.models import SessionCreate, SessionPublic, SessionUpdate, Subject
from server.deps import DbSession, Operator, PathId, QueryId, Viewer
from server.errors import errors, invalid

router = APIRouter(prefix="/sessions", tags=["sessions"])


def session_row(db: Session, session_id: int) -> LabSession:
    """The session's row (404 when there is none)."""
    ses = db.get(LabSession, session_id)
    if ses is None:
        raise HTTPException(404, f"no session {session_id}")
    return ses


@router.post("", response_model=SessionPublic, status_code=201)
def create_session(body: SessionCreate, db: DbSession, _: Operator) -> LabSession:
    if db.get(Subject, body.subject_id) is None:
        raise invalid("subject_id", f"no subject {body.subject_id}")
    ses = LabSession.model_validate(body)
    db.add(ses)
    db.commit()
    db.refresh(ses)
    return ses


@router.get("", response_model=list[SessionPublic])
def list_sessions(db: DbSession, _: Viewer, subject_id: QueryId = None) -> list[LabSession]:
    q = select(LabSession).order_by(col(LabSession.id))
    if subject_id is not None:
        q = q.where(LabSession.subject_id == subject_id)
    return list(db.exec(q).all())


@router.get("/{session_id}", response_model=SessionPublic, responses=errors(404))
def get_session(session_id: PathId, db: DbSession, _: Viewer) -> LabSession:
    return session_row(db, session_id)


@router.patch("/{session_id}", response_model=SessionPublic, responses=errors(404))
def update_session(session_id: PathId, body: SessionUpdate, db: DbSession, _: Operator) -> LabSession:
    ses = get_session(session_id, db, _)
    ses.sqlmodel_update(body.model_dump(exclude_unset=True))
    db.add(ses)
    db.commit()
    db.refresh(ses)
    return ses
