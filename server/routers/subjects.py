"""/subjects: pseudonymous subjects."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlmodel import col, select

from db.models import Subject, SubjectCreate, SubjectPublic, SubjectUpdate
from server.deps import DbSession, Operator, PathId, Viewer, add_unique
from server.errors import errors

router = APIRouter(prefix="/subjects", tags=["subjects"])


@router.post("", response_model=SubjectPublic, status_code=201, responses=errors(409))
def create_subject(body: SubjectCreate, db: DbSession, _: Operator) -> Subject:
    subj = Subject.model_validate(body)
    add_unique(db, subj, f"a subject with code {body.code!r} exists")
    return subj


@router.get("", response_model=list[SubjectPublic])
def list_subjects(db: DbSession, _: Viewer) -> list[Subject]:
    return list(db.exec(select(Subject).order_by(col(Subject.id))).all())


@router.get("/{subject_id}", response_model=SubjectPublic, responses=errors(404))
def get_subject(subject_id: PathId, db: DbSession, _: Viewer) -> Subject:
    subj = db.get(Subject, subject_id)
    if subj is None:
        raise HTTPException(404, f"no subject {subject_id}")
    return subj


@router.patch("/{subject_id}", response_model=SubjectPublic, responses=errors(404))
def update_subject(subject_id: PathId, body: SubjectUpdate, db: DbSession, _: Operator) -> Subject:
    subj = get_subject(subject_id, db, _)
    subj.sqlmodel_update(body.model_dump(exclude_unset=True))
    db.add(subj)
    db.commit()
    db.refresh(subj)
    return subj
