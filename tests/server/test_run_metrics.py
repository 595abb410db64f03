"""A run's tremor metrics as a clinician reads them (server.run_metrics, ``GET /runs/{id}/metrics``)
on stored recordings whose tremor is known: a 6 Hz sinusoid of set amplitude on a slow voluntary
movement, exo off and exo on."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from db.models import Protocol, ProtocolState, Run, RunState
from db.samples import ChunkWriter
from server.app import Settings, create_app
from server.auth import issue_token
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tests.support.service import local_client

ADMIN = "metrics-admin-token"
RATE = 250.0
DURATION = 10.0


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def recording(amp_rad: tuple[float, float], freq_hz: float = 6.0) -> np.ndarray:
    """Rows of a simulated run: the true wrist angle = a 0.2 Hz voluntary movement (the intended
    one) + a tremor of ``amp_rad`` [wfe, rud] at ``freq_hz``; the engine running throughout."""
    n = int(DURATION * RATE)
    t = np.arange(n) / RATE
    rows = np.full((n, TELEMETRY.width), np.nan)
    sl = TELEMETRY.slices
    rows[:, sl["cycle"]] = np.arange(n)[:, None]
    rows[:, sl["t_s"]] = t[:, None]
    rows[:, sl["engine_state"]] = float(EngineState.RUNNING.value)
    voluntary = np.column_stack([0.3 * np.sin(2 * np.pi * 0.2 * t), 0.1 * np.sin(2 * np.pi * 0.25 * t)])
    tremor = np.column_stack([a * np.sin(2 * np.pi * freq_hz * t) for a in amp_rad])
    rows[:, sl["sim_rho_intended_rad"]] = voluntary
    rows[:, sl["sim_rho_true_rad"]] = voluntary + tremor
    rows[:, sl["rho_rad"]] = voluntary + tremor
    rows[:, sl["u_out_nm"]] = np.column_stack([0.4 * np.cos(2 * np.pi * freq_hz * t), -0.7 * np.ones(n)])
    return rows


def store(c: TestClient, session_id: int, kind: str, rows: np.ndarray, protocol_id: int | None = None) -> int:
    db = c.app.state.db  # type: ignore[attr-defined]
    with Session(db) as s:
        run = Run(
            session_id=session_id, scenario={"controller": {"kind": kind}}, state=RunState.COMPLETED,
            sample_count=rows.shape[0], protocol_id=protocol_id, layout_signature=TELEMETRY.signature,
        )  # fmt: skip
        s.add(run)
        s.commit()
        s.refresh(run)
        rid = run.id or 0
    w = ChunkWriter(db, rid, cycle_col=TELEMETRY.slices["cycle"].start)
    w.add(rows)
    w.flush()
    return rid


def session_of_new_subject(c: TestClient, code: str) -> int:
    subj = c.post("/subjects", json={"code": code, "kind": "bench"}, headers=h()).json()
    return int(c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"])


def test_peak_amplitude_and_the_reduction_against_the_subjects_off_recording(client: TestClient) -> None:
    c = client
    ses = session_of_new_subject(c, "MT-1")
    off = store(c, ses, "off", recording((0.02, 0.01)))
    on = store(c, ses, "iorac", recording((0.004, 0.003)))
    r = c.get(f"/runs/{on}/metrics", headers=h())
    assert r.status_code == 200, r.text
    doc = r.json()
    assert (doc["run_id"], doc["controller"], doc["off_run_id"]) == (on, "iorac", off)
    m, m_off = doc["metrics"], doc["off_metrics"]
    assert m["analysed_s"] == pytest.approx(DURATION - 2.0, abs=0.01)  # from 2 s after the start
    assert m["peak_hz"] == [pytest.approx(6.0, abs=0.13)] * 2
    for j, (a_on, a_off) in enumerate(((0.004, 0.02), (0.003, 0.01))):
        assert m["tremor_band_power_rad2"][j] == pytest.approx(a_on**2 / 2, rel=0.03)  # a sinusoid's power
        assert m["tremor_rms_deg"][j] == pytest.approx(math.degrees(a_on) / math.sqrt(2), rel=0.02)
        assert m_off["tremor_rms_deg"][j] == pytest.approx(math.degrees(a_off) / math.sqrt(2), rel=0.02)
        # what is left of the intended movement is the tremor itself
        assert m["voluntary_tracking_rms_deg"][j] == pytest.approx(math.degrees(a_on) / math.sqrt(2), rel=0.02)
    red = doc["reduction_vs_off"]
    assert red["wfe"] == pytest.approx(1 - (0.004 / 0.02) ** 2, abs=0.005)
    assert red["rud"] == pytest.approx(1 - (0.003 / 0.01) ** 2, abs=0.005)
    assert m["max_abs_u_nm"] == pytest.approx(0.7)
    # the off recording itself has no earlier off recording to be read against
    first = c.get(f"/runs/{off}/metrics", headers=h()).json()
    assert first["off_run_id"] is None and first["reduction_vs_off"] is None and first["off_metrics"] is None
    # naming the off recording: the same answer; another subject's is refused
    assert c.get(f"/runs/{on}/metrics", params={"against": off}, headers=h()).json() == doc
    other = store(c, session_of_new_subject(c, "MT-2"), "off", recording((0.02, 0.01)))
    r = c.get(f"/runs/{on}/metrics", params={"against": other}, headers=h())
    assert r.status_code == 409 and "another subject" in r.json()["detail"]
    assert c.get("/runs/999/metrics", headers=h()).status_code == 404


def test_a_blinded_block_has_no_metrics_until_the_protocol_ends(client: TestClient) -> None:
    c = client
    ses = session_of_new_subject(c, "MT-3")
    db = c.app.state.db  # type: ignore[attr-defined]
    with Session(db) as s:
        p = Protocol(session_id=ses, state=ProtocolState.RUNNING, plan={}, blind=True)
        s.add(p)
        s.commit()
        s.refresh(p)
        pid = p.id
    rid = store(c, ses, "iorac", recording((0.004, 0.003)), protocol_id=pid)
    op = issue_token(db, "olga", "operator")
    r = c.get(f"/runs/{rid}/metrics", headers=h(op))
    assert r.status_code == 409 and "blinded" in r.json()["detail"]
    assert c.get(f"/runs/{rid}/metrics", headers=h()).status_code == 200  # an admin sees it
    with Session(db) as s:
        row = s.get(Protocol, pid)
        assert row is not None
        row.state = ProtocolState.COMPLETE
        s.add(row)
        s.commit()
    assert c.get(f"/runs/{rid}/metrics", headers=h(op)).status_code == 200
