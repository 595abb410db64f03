"""Batch studies started by the service (``/studies``, docs/studies.md): each is ``tawe study`` in
a process of its own at niceness 10 (the service's interpreter carries the engine's heartbeat and
the E-STOP; a live run's worker is real-time above it), writing under ``Settings.studies_dir``.

One study at a time, on the shipped example scenarios only (the service reads no scenario file
named by a caller). A watcher thread waits for the process and moves the row to its end state
(the state machine is :data:`STUDY_TRANSITIONS`); a study cut short by the service stopping is
``interrupted`` at the next start and can be resumed: the cases already recorded are kept.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from sqlalchemy.engine import Engine
from sqlmodel import Session, select

from db.models import Study, StudyState, utcnow
from tawe_lab.study import StudyStore

__all__ = ["STUDY_TRANSITIONS", "StudyError", "StudyRunner"]

log = logging.getLogger(__name__)

S = StudyState
STUDY_TRANSITIONS: dict[StudyState, frozenset[StudyState]] = {
    S.RUNNING: frozenset({S.COMPLETED, S.FAILED, S.CANCELLED, S.INTERRUPTED}),
    S.COMPLETED: frozenset(),
    S.FAILED: frozenset({S.RUNNING}),
    S.CANCELLED: frozenset({S.RUNNING}),
    S.INTERRUPTED: frozenset({S.RUNNING}),
}
PR_SET_PDEATHSIG = 1


class StudyError(Exception):
    """The study cannot do that now (a 409 with this message)."""


def _move(st: Study, to: StudyState, reason: str = "") -> None:
    if to not in STUDY_TRANSITIONS[StudyState(st.state)]:
        raise StudyError(f"study {st.id} is {StudyState(st.state).value}: it cannot become {to.value}")
    st.state = to
    if to == S.RUNNING:
        st.started_at, st.ended_at, st.reason = utcnow(), None, ""
    else:
        st.ended_at, st.reason = utcnow(), reason


def _child_setup() -> None:
    """In the study's process: below the service, and ended with it (Linux: SIGTERM when the
    service dies, so no orphan keeps writing a study the next service calls interrupted)."""
    os.setsid()
    os.nice(10)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class StudyRunner:
    """Starts, watches and cancels the service's studies."""

    def __init__(self, db: Engine, studies_dir: str | Path) -> None:
        self.db = db
        self.dir = Path(studies_dir)
        self._lock = threading.Lock()
        self._procs: dict[int, subprocess.Popen[bytes]] = {}
        self._cancelled: set[int] = set()
        self._stopping = False
        with Session(db) as s:  # what a stopped service left running
            for st in s.exec(select(Study).where(Study.state == S.RUNNING)).all():
                _move(st, S.INTERRUPTED, "the service stopped while it ran; resume it to run the cases not yet recorded")
                s.add(st)
            s.commit()

    def out_dir(self, study_id: int, name: str) -> Path:
        return self.dir / f"{study_id:05d}-{name}"

    def recorded(self, st: Study) -> int:
        """Cases recorded so far (results or errors), from the study's files."""
        if not st.out_dir:
            return 0
        return len(list(Path(st.out_dir, f"{st.name}.cases").glob("*.json")))

    def running(self) -> int | None:
        with self._lock:
            return next(iter(self._procs), None)

    def start(self, study_id: int) -> None:
        """Run (or resume) the study whose row is ``study_id``; StudyError while another runs."""
        with self._lock:
            if self._procs:
                raise StudyError(f"study {next(iter(self._procs))} is running: one study at a time")
            with Session(self.db) as s:
                st = s.get(Study, study_id)
                if st is None:
                    raise LookupError(f"no study {study_id}")
                if st.state != S.RUNNING:
                    _move(st, S.RUNNING)
                out = self.out_dir(study_id, st.name)
                out.mkdir(parents=True, exist_ok=True)
                (out / "spec.toml").write_text(st.spec, encoding="utf-8")
                st.out_dir = str(out)
                st.started_at = st.started_at or utcnow()
                s.add(st)
                s.commit()
                workers = st.workers
            argv = [sys.executable, "-m", "tawe_cli", "study", str(out / "spec.toml"), "--workers", str(workers)]
            argv += ["--out", str(out), "--json", str(out / "result.json")]
            (out / "result.json").unlink(missing_ok=True)
            log_file = open(out / "study.log", "ab")
            proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=log_file, preexec_fn=_child_setup)
            self._procs[study_id] = proc
        threading.Thread(target=self._watch, args=(study_id, proc, log_file), daemon=True, name=f"study-{study_id}").start()

    def _watch(self, study_id: int, proc: subprocess.Popen[bytes], log_file: Any) -> None:
        rc = proc.wait()
        log_file.close()
        with self._lock:
            self._procs.pop(study_id, None)
            cancelled = study_id in self._cancelled
            self._cancelled.discard(study_id)
        with Session(self.db) as s:
            st = s.get(Study, study_id)
            if st is None or st.state != S.RUNNING:
                return
            out = Path(st.out_dir)
            try:
                st.summary = json.loads((out / "result.json").read_text(encoding="utf-8"))
            except (OSError, ValueError):
                st.summary = {}
            if self._stopping:
                _move(st, S.INTERRUPTED, "the service stopped while it ran; resume it to run the cases not yet recorded")
            elif cancelled:
                _move(st, S.CANCELLED, "cancelled; resume it to run the cases not yet recorded")
            elif rc == 0:
                _move(st, S.COMPLETED)
            elif st.summary:
                _move(st, S.FAILED, f"{st.summary.get('n_failed', '?')} case(s) failed (recorded with their errors)")
            else:
                tail = (out / "study.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-3:]
                _move(st, S.FAILED, f"tawe study exited with {rc}: {' / '.join(tail) or 'no message'}")
            s.add(st)
            s.commit()

    def cancel(self, study_id: int) -> None:
        with self._lock:
            proc = self._procs.get(study_id)
            if proc is None or proc.poll() is not None:
                raise StudyError(f"study {study_id} is not running")
            try:
                os.killpg(proc.pid, signal.SIGTERM)  # the study and its cluster's workers
            except ProcessLookupError:  # it ended just now: its watcher records how
                raise StudyError(f"study {study_id} is not running") from None
            self._cancelled.add(study_id)

    def results(self, st: Study) -> list[dict[str, Any]]:
        """One row per recorded case: index, id, inputs, error and the headline metrics."""
        if not st.out_dir:
            return []
        rows = []
        for rec in StudyStore(st.out_dir, st.name).records().values():
            s = rec.get("summary") or {}
            rows.append(
                {
                    "case_index": rec.get("case_index"),
                    "case_id": rec["case_id"],
                    "inputs": rec.get("inputs", {}),
                    "error": rec.get("error"),
                    "case_wall_time_s": rec.get("wall_time_s"),
                    "tremor_power_reduction": s.get("tremor_power_reduction"),
                    "voluntary_tracking_rms_rad": s.get("voluntary_tracking_rms_rad"),
                    "max_abs_u_exo_nm": s.get("max_abs_u_exo_nm"),
                    "u_exo_hf_rms_nm": s.get("u_exo_hf_rms_nm"),
                    "trips": len(s.get("trips", [])),
                }
            )
        return sorted(rows, key=lambda r: r["case_index"] if r["case_index"] is not None else -1)

    def shutdown(self) -> None:
        """Stop what runs (its row becomes interrupted at the next start)."""
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
