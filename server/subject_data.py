"""A subject's data as a whole: what belongs to them, exported in one file, and deleted on
withdrawal (server.routers.subjects).

A subject owns their consents, safety-limit versions and sessions; a session owns its protocols,
runs, checklist entries and self-tests; a run owns its events and sample chunks. Parameter sets and studies are the lab's, not
a subject's, and stay. The export is a ZIP: ``subject.json`` (the subject, every consent, limits
version, session, protocol, run and event) and ``runs/run-<id>.parquet`` (every sample of each
run, the columns of ``GET /runs/{id}/export?format=parquet``). Withdrawal deletes all of it in one
transaction; the audit log's entry (who, when, how many rows of each kind) is what is left.
"""

from __future__ import annotations

import json
import tempfile
import zipfile
from dataclasses import dataclass, field
from typing import IO, Any

from sqlalchemy import Engine, delete, update
from sqlmodel import Session, col, select

from db.models import (
    ActuatorCheck,
    ChecklistEntry,
    Consent,
    Event,
    Protocol,
    ProtocolState,
    Run,
    RunState,
    SafetyLimitsSet,
    SampleChunk,
    ScaleRating,
    SelfTest,
    Subject,
)
from db.models import Session as LabSession
from server.streaming import streamed_chunks, write_parquet

__all__ = [
    "SubjectRows",
    "consent_refusal",
    "export_subject",
    "latest_consent",
    "live_work",
    "subject_rows",
    "withdraw_subject",
]


def latest_consent(db: Session, subject_id: int) -> Consent | None:
    """The newest consent on file for the subject (None: no run may start)."""
    q = select(Consent).where(Consent.subject_id == subject_id).order_by(col(Consent.id).desc())
    return db.exec(q).first()


def consent_refusal(db: Session, subject_id: int) -> str | None:
    """Why no run may start for the subject (a person with no consent on file), or None."""
    subj = db.get(Subject, subject_id)
    if (subj is not None and subj.kind == "bench") or latest_consent(db, subject_id) is not None:
        return None
    code = subj.code if subj is not None else str(subject_id)
    return (
        f"subject {code} has no consent on file: record the signed consent form first"
        f" (POST /subjects/{subject_id}/consent, or the subject's page)"
    )


# the other tables whose rows belong to a session (besides protocols and runs): exported and
# deleted with it, under these names
SESSION_OWNED: tuple[tuple[str, Any], ...] = (
    ("checklist", ChecklistEntry),
    ("selftests", SelfTest),
    ("scales", ScaleRating),
    ("actuator_checks", ActuatorCheck),
)


@dataclass
class SubjectRows:
    """Every row that belongs to one subject (ids in creation order)."""

    subject: Subject
    consents: list[Consent] = field(default_factory=list)
    limits: list[SafetyLimitsSet] = field(default_factory=list)
    sessions: list[LabSession] = field(default_factory=list)
    protocols: list[Protocol] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)
    session_owned: dict[str, list[Any]] = field(default_factory=dict)  # SESSION_OWNED's rows, by name

    @property
    def run_ids(self) -> list[int]:
        return [r.id for r in self.runs if r.id is not None]


def subject_rows(db: Session, subject: Subject) -> SubjectRows:
    sid = subject.id
    rows = SubjectRows(subject)
    rows.consents = list(db.exec(select(Consent).where(Consent.subject_id == sid).order_by(col(Consent.id))).all())
    rows.limits = list(
        db.exec(select(SafetyLimitsSet).where(SafetyLimitsSet.subject_id == sid).order_by(col(SafetyLimitsSet.id))).all()
    )
    rows.sessions = list(db.exec(select(LabSession).where(LabSession.subject_id == sid).order_by(col(LabSession.id))).all())
    ses_ids = [s.id for s in rows.sessions]
    if ses_ids:
        rows.protocols = list(
            db.exec(select(Protocol).where(col(Protocol.session_id).in_(ses_ids)).order_by(col(Protocol.id))).all()
        )
        rows.runs = list(db.exec(select(Run).where(col(Run.session_id).in_(ses_ids)).order_by(col(Run.id))).all())
    for name, table in SESSION_OWNED:
        rows.session_owned[name] = (
            list(db.exec(select(table).where(col(table.session_id).in_(ses_ids)).order_by(col(table.id))).all())
            if ses_ids
            else []
        )
    return rows


def live_work(rows: SubjectRows) -> str | None:
    """Why the subject's data cannot be deleted now (a run or protocol not ended), or None."""
    live = [r.id for r in rows.runs if not RunState(r.state).final]
    if live:
        return f"run {live[0]} of this subject has not ended: stop it first"
    open_ = [p.id for p in rows.protocols if not ProtocolState(p.state).ended]
    if open_:
        return f"protocol {open_[0]} of this subject has not ended: abort it first"
    return None


def _doc(db: Session, rows: SubjectRows) -> dict[str, Any]:
    def dump(row: Any) -> dict[str, Any]:
        return dict(row.model_dump(mode="json"))

    events: dict[int, list[dict[str, Any]]] = {rid: [] for rid in rows.run_ids}
    if rows.run_ids:
        for ev in db.exec(select(Event).where(col(Event.run_id).in_(rows.run_ids)).order_by(col(Event.id))).all():
            events[ev.run_id].append(dump(ev))
    return {
        "format": "tawe-subject-export/1",
        "subject": dump(rows.subject),
        "consents": [dump(c) for c in rows.consents],
        "safety_limits": [dump(x) for x in rows.limits],
        "sessions": [dump(s) for s in rows.sessions],
        "protocols": [dump(p) for p in rows.protocols],
        **{name: [dump(x) for x in rows.session_owned.get(name, [])] for name, _ in SESSION_OWNED},
        "runs": [{**dump(r), "events": events[r.id], "samples_file": f"runs/run-{r.id}.parquet"} for r in rows.runs if r.id],
    }


def export_subject(engine: Engine, rows: SubjectRows, doc_db: Session, out: IO[bytes]) -> None:
    """The subject's ZIP into ``out`` (module docstring); each run's samples streamed chunk by
    chunk into a temporary Parquet file first (memory bounded by one row group)."""
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("subject.json", json.dumps(_doc(doc_db, rows), indent=1, sort_keys=True))
        for rid in rows.run_ids:
            with tempfile.TemporaryFile() as tmp:
                write_parquet(tmp, streamed_chunks(engine, rid))
                tmp.seek(0)
                with zf.open(f"runs/run-{rid}.parquet", "w") as member:
                    while block := tmp.read(1 << 20):
                        member.write(block)


def withdraw_subject(db: Session, rows: SubjectRows) -> dict[str, int]:
    """Delete every row of the subject (one transaction); returns how many of each kind."""
    run_ids, ses_ids = rows.run_ids, [s.id for s in rows.sessions]
    counts = {"consents": len(rows.consents), "safety_limits": len(rows.limits), "sessions": len(ses_ids)}
    counts["protocols"], counts["runs"] = len(rows.protocols), len(run_ids)
    # the session-owned rows first: some point at runs (an actuator check at its two runs)
    owned = {
        name: _deleted(db, delete(table).where(col(table.session_id).in_(ses_ids))) if ses_ids else 0
        for name, table in SESSION_OWNED
    }
    if run_ids:
        counts["sample_chunks"] = _deleted(db, delete(SampleChunk).where(col(SampleChunk.run_id).in_(run_ids)))
        counts["events"] = _deleted(db, delete(Event).where(col(Event.run_id).in_(run_ids)))
        db.execute(update(Run).where(col(Run.replay_of).in_(run_ids)).values(replay_of=None))  # (all among them)
        db.execute(delete(Run).where(col(Run.id).in_(run_ids)))
    else:
        counts["sample_chunks"] = counts["events"] = 0
    counts |= owned
    if ses_ids:
        db.execute(delete(Protocol).where(col(Protocol.session_id).in_(ses_ids)))
        db.execute(delete(LabSession).where(col(LabSession.id).in_(ses_ids)))
    db.execute(delete(SafetyLimitsSet).where(col(SafetyLimitsSet.subject_id) == rows.subject.id))
    db.execute(delete(Consent).where(col(Consent.subject_id) == rows.subject.id))
    db.execute(delete(Subject).where(col(Subject.id) == rows.subject.id))
    db.commit()
    return counts


def _deleted(db: Session, stmt: Any) -> int:
    return int(db.execute(stmt).rowcount or 0)  # type: ignore[attr-defined]
