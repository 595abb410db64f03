"""A clinical session stored as the service leaves it, without an engine (the session report's
tests): a person with consent, a checklist overridden, scales before and after, an off run and an
active run of a known tremor (with a trip and an E-STOP), and a blinded protocol's block."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi.testclient import TestClient
from sqlmodel import Session

from db.models import Event, Protocol, Run, RunState
from db.samples import ChunkWriter
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tests.support.service import CONSENT

__all__ = ["RATE", "clinical_session", "tremor_run"]

RATE = 250.0


def h(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def tremor_run(
    c: TestClient,
    session_id: int,
    controller: str,
    amplitude_deg: tuple[float, float],
    *,
    seed: int,
    seconds: float = 12.0,
    protocol: tuple[int, int] | None = None,
    active: bool = False,
    sweep_deg: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> int:
    """A completed simulated run whose true wrist angle is a 5.5 Hz (WFE) and 6.5 Hz (RUD) tremor
    of ``amplitude_deg`` plus a little noise, the controller running from t = 1 s (``active``: the
    BMFLC on). ``sweep_deg`` [[lo, hi] WFE, [lo, hi] RUD]: a slow voluntary sweep (0.1 Hz, 0.13 Hz)
    through that range under the tremor, as in a range-of-motion test."""
    db = c.app.state.db  # type: ignore[attr-defined]
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    rng = np.random.default_rng(seed)
    rows = np.full((n, TELEMETRY.width), np.nan)
    sl = TELEMETRY.slices
    rows[:, sl["t_s"]] = t[:, None]
    rows[:, sl["cycle"]] = np.arange(n)[:, None]
    rows[:, sl["engine_state"]] = np.where(t >= 1.0, EngineState.RUNNING.value, EngineState.ARMED.value)[:, None]
    true = np.column_stack(
        [np.radians(a) * np.sin(2 * np.pi * f * t) for a, f in zip(amplitude_deg, (5.5, 6.5), strict=True)]
    ) + rng.normal(0.0, 1e-4, (n, 2))
    if sweep_deg is not None:
        for j, ((lo, hi), f) in enumerate(zip(sweep_deg, (0.1, 0.13), strict=True)):
            true[:, j] += np.radians((lo + hi) / 2 + (hi - lo) / 2 * np.sin(2 * np.pi * f * t))
    rows[:, sl["sim_rho_true_rad"]] = true
    rows[:, sl["sim_rho_intended_rad"]] = 0.0
    rows[:, sl["rho_rad"]] = true
    rows[:, sl["u_out_nm"]] = 0.1 * rng.standard_normal((n, 2)) if controller != "off" else 0.0
    with Session(db) as s:
        run = Run(
            session_id=session_id,
            scenario={
                "run": {"duration_s": seconds},
                "controller": {"kind": controller, "active": active},
                "safety": {"torque_max_nm": 1.5},
            },
            snapshot={"parameters": {}, "mode": "sim", "safety_limits": {"source": "scenario", "id": None, "version": None}},
            state=RunState.COMPLETED,
            sample_count=n,
            layout_signature=TELEMETRY.signature,
            code_version="tawe-lab 0.1.0 (test)",
            protocol_id=None if protocol is None else protocol[0],
            protocol_block=None if protocol is None else protocol[1],
        )
        s.add(run)
        s.commit()
        s.refresh(run)
        rid = run.id or 0
    w = ChunkWriter(db, rid, cycle_col=sl["cycle"].start)
    w.add(rows)
    w.flush()
    return rid


def clinical_session(c: TestClient, token: str) -> dict[str, Any]:
    """A person with consent, a session with an incomplete checklist overridden, scales before and
    after, an off run and an active run (with a trip and an E-STOP), and a blinded protocol whose
    one block has run."""
    subj = c.post("/subjects", json={"code": "ET-REP-1", "diagnosis": "essential_tremor", "year_of_birth": 1948,
                                     "affected_side": "right", "consent": CONSENT}, headers=h(token)).json()  # fmt: skip
    ses = c.post("/sessions", json={"subject_id": subj["id"], "medication_state": "off", "notes": "<b>visit</b> 1"},
                 headers=h(token)).json()["id"]  # fmt: skip
    c.put(f"/sessions/{ses}/checklist/skin", json={"note": "intact"}, headers=h(token))
    c.post(f"/sessions/{ses}/checklist/override", json={"reason": "self-test port unplugged, checked by hand"}, headers=h(token))
    c.post(f"/sessions/{ses}/scales", json={"scale": "tetras_ul", "timepoint": "before",
                                            "scores": {"postural_forward_right": 3, "kinetic_right": 2.5}}, headers=h(token))  # fmt: skip
    c.post(f"/sessions/{ses}/scales", json={"scale": "tetras_ul", "timepoint": "after",
                                            "scores": {"postural_forward_right": 1.5, "kinetic_right": 2}}, headers=h(token))  # fmt: skip
    off = tremor_run(c, ses, "off", (2.0, 1.0), seed=1)
    active = tremor_run(c, ses, "iorac", (0.5, 0.4), seed=2)
    db = c.app.state.db  # type: ignore[attr-defined]
    with Session(db) as s:
        s.add(Event(run_id=active, t_s=9.5, kind="trip", cause="torque_limit", values={"u_nm": 1.6}))
        s.add(Event(run_id=active, t_s=9.6, kind="command", cause="estop", values={"by": "admin"}))
        s.add(Event(run_id=active, t_s=0.1, kind="command", cause="arm", values={}))  # routine: not in the report
        proto = Protocol(session_id=ses, state="running", blind=True, plan={"rest_s": 0.0},
                         blocks=[{"index": 0, "condition": "active", "duration_s": 12.0, "run_id": None, "state": "completed"}])  # fmt: skip
        s.add(proto)
        s.commit()
        s.refresh(proto)
        pid = proto.id or 0
    blinded = tremor_run(c, ses, "iorac", (0.3, 0.3), seed=3, protocol=(pid, 0))
    with Session(db) as s:
        p = s.get(Protocol, pid)
        assert p is not None
        p.blocks = [{**p.blocks[0], "run_id": blinded}]
        s.add(p)
        s.commit()
    return {"subject": subj, "session": ses, "off": off, "active": active, "blinded": blinded, "protocol": pid}
