"""`tawe serve` stopped by a signal while a run drives the exoskeleton: SIGTERM to the service (a
service manager) or SIGINT to its process group (Ctrl-C in its terminal, which reaches the engine
worker too). Either way torque goes off, the run ends final and everything recorded is stored."""

from __future__ import annotations

import os
import signal
import time

import httpx
import numpy as np
import pytest
from sqlmodel import Session

from db.engine import make_engine
from db.models import Run
from db.samples import iter_chunks
from server.process import started_service
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.protocols import SHARED_HOST_SAFETY, block_scenario

pytestmark = pytest.mark.realtime  # the service and its worker on the wall clock

TOKEN = "signal-test-admin"
SL = TELEMETRY.slices


@pytest.mark.parametrize("how", ["sigterm_to_the_service", "sigint_to_its_group"])
def test_a_signal_ends_the_live_run_with_torque_off_and_stores_it(tmp_path: object, how: str) -> None:
    db_url = f"sqlite:///{tmp_path}/svc.db"
    with (
        started_service(TOKEN, db_url=db_url) as svc,
        httpx.Client(base_url=svc.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60.0) as c,
    ):
        subj = c.post("/subjects", json={"code": "SIG-1", "kind": "bench"}).json()
        ses = c.post("/sessions", json={"subject_id": subj["id"]}).json()
        sc = block_scenario("passive", 60.0, SHARED_HOST_SAFETY)
        sc["controller"]["exo_on_s"] = 0.5
        run = c.post("/runs", json={"session_id": ses["id"], "scenario": sc})
        assert run.status_code == 201, run.text
        rid = run.json()["id"]
        assert c.post(f"/runs/{rid}/arm").status_code == 200 and c.post(f"/runs/{rid}/start").status_code == 200
        end = time.monotonic() + 60.0
        while c.get(f"/runs/{rid}").json()["sample_count"] < 500:  # 2 s stored, torque on from 0.5 s
            assert time.monotonic() < end, "the run stored too little"
            time.sleep(0.1)
        assert c.get(f"/runs/{rid}").json()["state"] == "running"
        if how == "sigterm_to_the_service":
            svc.process.send_signal(signal.SIGTERM)
        else:
            os.killpg(svc.process.pid, signal.SIGINT)
        # uvicorn shuts down gracefully, then re-raises the signal it caught: exit by that signal
        rc = svc.process.wait(30.0)
        assert rc in (0, -signal.SIGTERM, -signal.SIGINT), (
            svc.process.stderr.read().decode()[-2000:] if svc.process.stderr else ""
        )
    db = make_engine(db_url)
    try:
        with Session(db) as s:
            stored = np.vstack(list(iter_chunks(s, rid)))
            back = s.get(Run, rid)
            assert back is not None and back.ended_at is not None
            if how == "sigterm_to_the_service":  # the service stopped the run on its way out
                assert (back.state, back.reason) == ("stopped", "the service shut down")
            else:  # the worker's own SIGINT may trip it first
                assert back.state in ("stopped", "aborted"), back.reason
            assert back.sample_count == stored.shape[0] > 500
        cycles = stored[:, SL["cycle"]][:, 0]
        assert np.all(np.diff(cycles) == 1)  # nothing lost on the way out
        torque = stored[:, SL["torque_enabled"]][:, 0]
        assert torque.max() == 1.0 and torque[-1] == 0.0  # it drove the servos, and its last frame has torque off
        assert np.all(stored[-1, SL["u_out_nm"]] == 0.0)
        assert stored[-1, SL["engine_state"]][0] in (EngineState.IDLE.value, EngineState.ESTOP.value)
    finally:
        db.dispose()
