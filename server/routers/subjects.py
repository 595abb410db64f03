"""/subjects: pseudonymous subjects with a clinical profile (no names), their consent on file,
their data exported whole, and their withdrawal (server.subject_data)."""

from __future__ import annotations

from typing import IO

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, Field
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session, col, select

from db.models import AuditLog, Consent, ConsentCreate, ConsentPublic, Subject, SubjectCreate, SubjectPublic, SubjectUpdate
from server.deps import Admin, DbSession, Operator, PathId, Viewer
from server.errors import errors
from server.streaming import file_blocks
from server.subject_data import export_subject, latest_consent, live_work, subject_rows, withdraw_subject

router = APIRouter(prefix="/subjects", tags=["subjects"])


class Withdrawal(BaseModel):
    reason: str = Field(default="", max_length=500, description="kept in the audit log with the counts")


class Withdrawn(BaseModel):
    subject_id: int
    code: str
    deleted: dict[str, int] = Field(
        description="rows deleted of each kind: consents, safety_limits, sessions, checklist, selftests, protocols, runs, events,"
        " sample_chunks"
    )


def _public(db: Session, subj: Subject) -> SubjectPublic:
    c = latest_consent(db, subj.id or 0)
    return SubjectPublic.model_validate(subj, update={"consent": None if c is None else ConsentPublic.model_validate(c)})


@router.post("", response_model=SubjectPublic, status_code=201, responses=errors(403, 409))
def create_subject(body: SubjectCreate, db: DbSession, who: Operator) -> SubjectPublic:
    """A subject; with ``consent``, their signed consent is recorded in the same transaction.
    A bench subject (not a person) needs an admin."""
    if body.kind == "bench" and who.role != "admin":
        raise HTTPException(403, "a bench subject (no consent needed) is an admin's to create")
    subj = Subject.model_validate(body.model_dump(exclude={"consent"}))
    db.add(subj)
    try:
        db.flush()  # the subject's id, for its consent (one commit below: both or neither)
    except IntegrityError:
        db.rollback()
        raise HTTPException(409, f"a subject with code {body.code!r} exists") from None
    if body.consent is not None:
        assert subj.id is not None
        db.add(Consent(subject_id=subj.id, recorded_by=who.name, **body.consent.model_dump()))
    db.commit()
    db.refresh(subj)
    return _public(db, subj)


@router.get("", response_model=list[SubjectPublic])
def list_subjects(db: DbSession, _: Viewer) -> list[SubjectPublic]:
    return [_public(db, s) for s in db.exec(select(Subject).order_by(col(Subject.id))).all()]


def subject_row(db: Session, subject_id: int) -> Subject:
    subj = db.get(Subject, subject_id)
    if subj is None:
        raise HTTPException(404, f"no subject {subject_id}")
    return subj


@router.get("/{subject_id}", response_model=SubjectPublic, responses=errors(404))
def get_subject(subject_id: PathId, db: DbSession, _: Viewer) -> SubjectPublic:
    return _public(db, subject_row(db, subject_id))


@router.patch("/{subject_id}", response_model=SubjectPublic, responses=errors(404))
def update_subject(subject_id: PathId, body: SubjectUpdate, db: DbSession, _: Operator) -> SubjectPublic:
    subj = subject_row(db, subject_id)
    subj.sqlmodel_update(body.model_dump(exclude_unset=True))
    db.add(subj)
    db.commit()
    db.refresh(subj)
    return _public(db, subj)


@router.post("/{subject_id}/consent", response_model=ConsentPublic, status_code=201, responses=errors(404))
def record_consent(subject_id: PathId, body: ConsentCreate, db: DbSession, who: Operator) -> Consent:
    """Record a signed consent form (its version and the day it was signed). Every consent is
    kept; the newest is the one on file."""
    subject_row(db, subject_id)
    c = Consent(subject_id=subject_id, recorded_by=who.name, **body.model_dump())
    db.add(c)
    db.commit()
    db.refresh(c)
    return c


@router.get("/{subject_id}/consent", response_model=list[ConsentPublic], responses=errors(404))
def list_consents(subject_id: PathId, db: DbSession, _: Viewer) -> list[Consent]:
    subject_row(db, subject_id)
    return list(db.exec(select(Consent).where(Consent.subject_id == subject_id).order_by(col(Consent.id))).all())


@router.get(
    "/{subject_id}/export",
    response_model=None,
    responses={**errors(404), 200: {"content": {"application/zip": {}}, "description": "the subject's data, whole"}},
)
def export(subject_id: PathId, request: Request, db: DbSession, who: Admin) -> StreamingResponse:
    """Everything stored of the subject in one ZIP (server.subject_data): ``subject.json`` with
    the subject, consents, safety-limit versions, sessions, protocols, runs and their events, and
    ``runs/run-<id>.parquet`` with every sample of each run. Admins only: it is the whole record,
    and each export is in the audit log."""
    subj = subject_row(db, subject_id)
    rows = subject_rows(db, subj)
    code, n_sessions, n_runs = subj.code, len(rows.sessions), len(rows.runs)
    db.add(
        AuditLog(user=who.name, method="GET", path=request.url.path, status=200,
                 detail=f"subject {code} exported: {n_sessions} sessions, {n_runs} runs")
    )  # fmt: skip
    db.commit()
    engine = request.app.state.db

    def write(f: IO[bytes]) -> None:  # after this request's session has closed: a session of its own
        with Session(engine) as s:
            again = s.get(Subject, subject_id)
            if again is not None:  # (withdrawn meanwhile: an empty file)
                export_subject(engine, subject_rows(s, again), s, f)

    return StreamingResponse(
        file_blocks(write),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="subject-{code}.zip"'},
    )


@router.post("/{subject_id}/withdraw", response_model=Withdrawn, responses=errors(404, 409))
def withdraw(subject_id: PathId, request: Request, db: DbSession, _: Admin, body: Withdrawal | None = None) -> Withdrawn:
    """The subject withdraws: every row of theirs is deleted, at once and for good (export it
    first if it is to be handed over). Refused while a run or protocol of theirs has not ended.
    The audit log keeps who did it, when, the subject's code and how many rows of each kind went:
    nothing else is left."""
    subj = subject_row(db, subject_id)
    rows = subject_rows(db, subj)
    why = live_work(rows)
    if why is not None:
        raise HTTPException(409, why)
    counts = withdraw_subject(db, rows)
    reason = (body.reason if body else "").strip()
    summary = ", ".join(f"{n} {k}" for k, n in counts.items())
    request.state.audit_detail = f"subject {subj.code} withdrawn: deleted {summary}" + (f" (reason: {reason})" if reason else "")
    return Withdrawn(subject_id=subject_id, code=subj.code, deleted=counts)
