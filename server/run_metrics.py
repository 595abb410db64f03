"""Tremor metrics of a stored run, as a clinician reads them (issue #24): per DOF the tremor's
peak frequency, its band power and RMS amplitude in degrees, the voluntary tracking error
(simulation), the largest torque, and the reduction against the subject's off recording.

One computation serves a protocol's blocks (server.protocols) and ``GET /runs/{id}/metrics``:
:func:`tawe_lab.protocols.block_metrics` on the run's rows (the true wrist angle in simulation,
the measured y on the device; the first seconds after the controller starts left out).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import Run, RunState
from db.models import Session as LabSession
from db.samples import iter_chunks
from tawe_engine.signals import welch_psd
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.feedback_choice import advise
from tawe_lab.protocols import analysed_rows, block_metrics, reduction

__all__ = [
    "RunSeries",
    "controller_kind",
    "newest_off_run",
    "reduction_vs",
    "run_metrics",
    "run_metrics_against_off",
    "run_series",
    "run_spectrum",
]


@dataclass(frozen=True)
class RunSeries:
    """A stored run's rows as its metrics judge them: ``t_s`` (n,) engine time; ``started`` (n,)
    the controller running; ``angle`` (n, 2) [wfe, rud] rad, the true wrist angle in simulation,
    the measured y on the device; ``u_nm`` (n, 2); ``intended`` (n, 2) the voluntary movement
    (simulation) or None; ``rate_hz``; ``simulated``; ``measured`` (n, 2) the measured wrist
    angle y, what the engine's limits act on, in either mode."""

    t_s: np.ndarray
    started: np.ndarray
    angle: np.ndarray
    u_nm: np.ndarray
    intended: np.ndarray | None
    rate_hz: float
    simulated: bool
    measured: np.ndarray

    @property
    def analysed(self) -> np.ndarray:
        """(n,) bool: the rows the metrics are computed over (tawe_lab.protocols.analysed_rows)."""
        return analysed_rows(self.t_s, self.started)


def run_series(db: Engine, run_id: int) -> RunSeries:
    """The run's stored rows (:class:`RunSeries`; empty arrays when none are stored)."""
    sl = TELEMETRY.slices
    with Session(db) as s:
        parts = list(iter_chunks(s, run_id))
    if not parts:
        return RunSeries(np.empty(0), np.empty(0, bool), np.empty((0, 2)), np.empty((0, 2)), None, 250.0, False, np.empty((0, 2)))
    a = np.vstack(parts)
    t = a[:, sl["t_s"]][:, 0]
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 250.0
    started = a[:, sl["engine_state"]][:, 0] == float(EngineState.RUNNING.value)
    true = a[:, sl["sim_rho_true_rad"]]
    simulated = bool(np.any(np.isfinite(true)))
    angle = true if simulated else a[:, sl["rho_rad"]]
    intended = a[:, sl["sim_rho_intended_rad"]] if simulated else None
    return RunSeries(t, started, angle, a[:, sl["u_out_nm"]], intended, rate, simulated, a[:, sl["rho_rad"]])


def run_metrics(db: Engine, run_id: int) -> dict[str, Any]:
    """:func:`tawe_lab.protocols.block_metrics` of the run's stored rows."""
    r = run_series(db, run_id)
    return block_metrics(r.t_s, r.started, r.angle, r.u_nm, r.rate_hz, r.intended)


def controller_kind(run: Run) -> str:
    return str((run.scenario.get("controller") or {}).get("kind", "off"))


def newest_off_run(s: Session, run: Run) -> Run | None:
    """The subject's newest ended run with the controller off and samples stored, recorded before
    ``run`` (any of the subject's sessions): the exo-off baseline a reduction is read against."""
    ses = s.get(LabSession, run.session_id)
    if ses is None:
        return None
    sessions = select(LabSession.id).where(LabSession.subject_id == ses.subject_id)
    q = (
        select(Run)
        .where(col(Run.session_id).in_(sessions), col(Run.id) < (run.id or 0), Run.sample_count > 0)
        .order_by(col(Run.id).desc())
    )
    for cand in s.exec(q):
        if RunState(cand.state).final and controller_kind(cand) == "off":
            return cand
    return None


def reduction_vs(metrics: dict[str, Any], off: dict[str, Any]) -> dict[str, float] | None:
    """{"wfe", "rud"}: 1 − power / the off recording's power, per DOF (None without both)."""
    p_off = off["tremor_band_power_rad2"]
    if None in p_off:
        return None
    wfe, rud = reduction(list(metrics["tremor_band_power_rad2"]), list(p_off))
    return None if wfe is None or rud is None else {"wfe": wfe, "rud": rud}


def run_metrics_against_off(db: Engine, s: Session, run: Run, off: Run | None = None) -> dict[str, Any]:
    """``{"metrics", "off_run_id", "off_metrics", "reduction_vs_off"}`` of ``run``: its metrics and
    the reduction against ``off`` (default: :func:`newest_off_run`; none there, all None). The one
    reading of ``GET /runs/{id}/metrics`` and of the session report."""
    assert run.id is not None
    off = newest_off_run(s, run) if off is None else off
    m = run_metrics(db, run.id)
    m_off = None if off is None or off.id is None else run_metrics(db, off.id)
    return {
        "metrics": m,
        "off_run_id": None if off is None else off.id,
        "off_metrics": m_off,
        "reduction_vs_off": None if m_off is None else reduction_vs(m, m_off),
    }


def feedback_advice(series: RunSeries) -> dict[str, Any] | None:
    """tawe_lab.feedback_choice.advise on an exo-off recording's measured wrist angles over its
    analysed rows (what the device sees; None when fewer than 64 finite rows)."""
    y = series.measured[series.analysed]
    if y.shape[0] < 64 or not np.all(np.isfinite(y)):
        return None
    return advise(y, series.rate_hz)


def run_spectrum(series: RunSeries, f_max_hz: float = 20.0) -> tuple[np.ndarray, np.ndarray] | None:
    """The Welch PSD (4 s half-overlapping Hann segments, tawe_engine.signals.welch_psd) of the
    judged wrist angle over the analysed rows, in degrees: (f (m,) Hz up to ``f_max_hz``, psd
    (2, m) deg²/Hz [wfe, rud]); None when fewer than 64 finite rows are analysed."""
    a = series.angle[series.analysed]
    if a.shape[0] < 64 or not np.all(np.isfinite(a)):
        return None
    parts = [welch_psd(np.degrees(a[:, j]), series.rate_hz) for j in range(2)]
    f = parts[0][0]
    keep = f <= f_max_hz
    return f[keep], np.vstack([p[keep] for _, p in parts])
