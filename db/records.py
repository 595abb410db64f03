"""Run records made and checked outside the service: a run row with its own subject and session
(headless recordings through ``server.supervisor.RunSupervisor``: benchmarks, tests), and a read
back of everything a run stored."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session

from db.models import Run, Subject
from db.models import Session as LabSession
from db.samples import iter_chunks
from tawe_engine.telemetry import TELEMETRY

__all__ = ["layout_mismatch", "new_run_row", "stored_summary"]


def layout_mismatch(run: Run) -> str | None:
    """Why this version cannot decode the run's samples (they were stored with another telemetry
    layout), or None when it can."""
    if run.layout_signature and run.layout_signature != TELEMETRY.signature:
        return f"run {run.id} was recorded with telemetry layout {run.layout_signature}; this version reads {TELEMETRY.signature}"
    return None


def new_run_row(db: Engine, scenario: dict[str, Any], subject_code: str = "bench") -> int:
    """A subject, a session and a run row; the run's id."""
    with Session(db) as s:
        subj = Subject(code=subject_code, kind="bench")  # a headless record, not a person
        s.add(subj)
        s.commit()
        s.refresh(subj)
        ses = LabSession(subject_id=subj.id or 0)
        s.add(ses)
        s.commit()
        s.refresh(ses)
        run = Run(session_id=ses.id or 0, scenario=scenario)
        s.add(run)
        s.commit()
        s.refresh(run)
        return run.id or 0


def stored_summary(db: Engine, run_id: int, cycle_col: int) -> dict[str, Any]:
    """A run's chunks read back: ``stored`` rows, cycle ``gaps`` or duplicates (the cycle index
    in column ``cycle_col`` must count up by one from 0), ``sum`` of every value (a checksum) and
    the ``run`` row as a dict."""
    stored, expected_next, gaps, total = 0, 0, 0, 0.0
    with Session(db) as s:
        for rows in iter_chunks(s, run_id):
            c = rows[:, cycle_col].astype(np.int64)
            gaps += int(c[0] != expected_next) + int(np.any(np.diff(c) != 1))
            expected_next = int(c[-1]) + 1
            stored += rows.shape[0]
            total += float(np.nansum(rows))
        run = s.get(Run, run_id)
        if run is None:
            raise LookupError(f"run {run_id} is not in the database")
        return {"stored": stored, "gaps": gaps, "sum": total, "run": run.model_dump()}
