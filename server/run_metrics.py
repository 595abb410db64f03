"""Tremor metrics of a stored run, as a clinician reads them (issue #24): per DOF the tremor's
peak frequency, its band power and RMS amplitude in degrees, the voluntary tracking error
(simulation), the largest torque, and the reduction against the subject's off recording.

One computation serves a protocol's blocks (server.protocols) and ``GET /runs/{id}/metrics``:
:func:`tawe_lab.protocols.block_metrics` on the run's rows (the true wrist angle in simulation,
the measured y on the device; the first seconds after the controller starts left out).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import Run, RunState
from db.models import Session as LabSession
from db.samples import iter_chunks
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.protocols import block_metrics, reduction

__all__ = ["controller_kind", "newest_off_run", "reduction_vs", "run_metrics"]


def run_metrics(db: Engine, run_id: int) -> dict[str, Any]:
    """:func:`tawe_lab.protocols.block_metrics` of the run's stored rows."""
    sl = TELEMETRY.slices
    with Session(db) as s:
        parts = list(iter_chunks(s, run_id))
    if not parts:
        return block_metrics(np.empty(0), np.empty(0, bool), np.empty((0, 2)), np.empty((0, 2)), 250.0)
    a = np.vstack(parts)
    t = a[:, sl["t_s"]][:, 0]
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 250.0
    started = a[:, sl["engine_state"]][:, 0] == float(EngineState.RUNNING.value)
    true = a[:, sl["sim_rho_true_rad"]]
    simulated = bool(np.any(np.isfinite(true)))
    angle = true if simulated else a[:, sl["rho_rad"]]
    intended = a[:, sl["sim_rho_intended_rad"]] if simulated else None
    return block_metrics(t, started, angle, a[:, sl["u_out_nm"]], rate, intended)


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
