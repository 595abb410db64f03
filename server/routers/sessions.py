"""/sessions: a subject's visit."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlmodel import col, select

from db.models import Session as LabSession
from db.models import SessionCreate, SessionPublic, SessionUpdate, Subject
from server.deps import DbSession, Operator, Viewer

router = APIRouter(prefix="/sessions", tags=["sessions"])


@router.post("", response_model=SessionPublic, status_code=201)
def create_session(body: SessionCreate, db: DbSession, _: Operator) -> LabSession:
    if db.get(Subject, body.subject_id) is None:
        raise HTTPException(422, f"subject_id: no subject {body.subject_id}")
    ses = LabSession.model_validate(body)
    db.add(ses)
    db.commit()
    db.refresh(ses)
    return ses


@router.get("", response_model=list[SessionPublic])
def list_sessions(db: DbSession, _: Viewer, subject_id: int | None = None) -> list[LabSession]:
    q = select(LabSession).order_by(col(LabSession.id))
    if subject_id is not None:
        q = q.where(LabSession.subject_id == subject_id)
    return list(db.exec(q).all())


@router.get("/{session_id}", response_model=SessionPublic)
def get_session(session_id: int, db: DbSession, _: Viewer) -> LabSession:
    ses = db.get(LabSession, session_id)
    if ses is None:
        raise HTTPException(404, f"no session {session_id}")
    return ses


@router.patch("/{session_id}", response_model=SessionPublic)
def update_session(session_id: int, body: SessionUpdate, db: DbSession, _: Operator) -> LabSession:
    ses = get_session(session_id, db, _)
    ses.sqlmodel_update(body.model_dump(exclude_unset=True))
    db.add(ses)
    db.commit()
    db.refresh(ses)
    return ses
