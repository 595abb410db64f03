"""Protocols run by the service (server.protocols, /protocols): a randomized, blinded protocol
to the end with its summary; prompts; pause and resume (the block run again); abort; an E-STOP
aborts it and resume is refused while latched; a restart leaves it interrupted."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import scipy.io
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from db.engine import make_engine
from db.models import AuditLog, Protocol, ProtocolState
from server.app import Settings, create_app
from server.auth import issue_token
from server.protocols import ProtocolExecutor
from server.supervisor import RunSupervisor
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tests.support.service import local_client

ADMIN = "protocols-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def session(c: TestClient, code: str) -> int:
    subj = c.post("/subjects", json={"code": code, "kind": "bench"}, headers=h()).json()
    # this shared or virtual host stalls now and then: the subject's limits for it
    assert (
        c.post("/safety-limits", json={"subject_id": subj["id"], "limits": dict(SHARED_HOST_SAFETY)}, headers=h()).status_code
        == 201
    )
    return int(c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"])


def wait_for(c: TestClient, pid: int, states: set[str], timeout_s: float = 120.0, token: str = ADMIN) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    while True:
        p: dict[str, Any] = c.get(f"/protocols/{pid}", headers=h(token)).json()
        if p["state"] in states or time.monotonic() > end:
            assert p["state"] in states, p
            return p
        time.sleep(0.1)


def test_a_plan_is_checked_before_anything_runs(client: TestClient) -> None:
    c = client
    sid = session(c, "PLAN-1")
    ok = {"session_id": sid, "blocks": [{"condition": "off", "duration_s": 5}], "rest_s": 0}
    for bad, where in (
        ({**ok, "session_id": 999}, "session_id"),
        ({**ok, "blocks": []}, "blocks"),
        ({**ok, "blocks": [{"condition": "placebo", "duration_s": 5}]}, "condition"),
        ({**ok, "blocks": [{"condition": "off", "duration_s": 1}]}, "duration_s"),
        ({**ok, "example": "nope"}, "example"),
        ({**ok, "scenario": {"run": {"duraton_s": 3}}}, "scenario"),
    ):
        r = c.post("/protocols", json=bad, headers=h())
        assert r.status_code == 422 and where in str(r.json()["detail"]), (bad, r.text)
    viewer = issue_token(c.app.state.db, "vic", "viewer")  # type: ignore[attr-defined]
    assert c.post("/protocols", json=ok, headers=h(viewer)).status_code == 403
    # blinded: hidden from the operator until an admin unblinds it (audited)
    op = issue_token(c.app.state.db, "otto", "operator")  # type: ignore[attr-defined]
    blind = {**ok, "blocks": [{"condition": "active", "duration_s": 5}, {"condition": "off", "duration_s": 5}], "blind": True}
    bp = c.post("/protocols", json=blind, headers=h(op)).json()
    assert [b["condition"] for b in bp["blocks"]] == ["blinded", "blinded"] and bp["summary"] is None
    assert c.post(f"/protocols/{bp['id']}/unblind", headers=h(op)).status_code == 403
    assert c.post(f"/protocols/{bp['id']}/unblind", headers=h()).json()["unblinded_by"] == "admin"
    seen = c.get(f"/protocols/{bp['id']}", headers=h(op)).json()
    assert [b["condition"] for b in seen["blocks"]] == ["active", "off"] and seen["blinded"] is False
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        details = [a.detail for a in s.exec(select(AuditLog)).all()]
    assert f"protocol {bp['id']} unblinded by 'admin'" in details
    p = c.post("/protocols", json=ok, headers=h()).json()
    assert p["state"] == "created" and p["blocks"][0]["state"] == "pending"
    assert c.post(f"/protocols/{p['id']}/resume", headers=h()).status_code == 409  # nothing to resume
    assert c.post(f"/protocols/{p['id']}/abort", headers=h()).json()["state"] == "aborted"
    assert c.post(f"/protocols/{p['id']}/start", headers=h()).status_code == 409


@pytest.mark.realtime  # engine workers on the wall clock
def test_a_randomized_blinded_protocol_runs_to_its_summary(client: TestClient) -> None:
    c = client
    sid = session(c, "PROTO-1")
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    blocks = [{"condition": k, "duration_s": 4.0} for k in ("off", "passive", "sham")]  # active: the browser test's
    body = {"session_id": sid, "blocks": blocks, "rest_s": 0.2, "randomize": {"seed": 11}, "blind": True}
    p = c.post("/protocols", json=body, headers=h(op)).json()
    pid = p["id"]
    assert p["seed"] == 11 and p["blinded"] is True and {b["condition"] for b in p["blocks"]} == {"blinded"}
    admin_view = c.get(f"/protocols/{pid}", headers=h()).json()
    order = [b["condition"] for b in admin_view["blocks"]]
    assert sorted(order) == sorted(["off", "passive", "sham"]) and admin_view["blinded"] is False
    assert c.post(f"/protocols/{pid}/start", headers=h(op)).json()["state"] == "running"
    # while it runs, the operator sees no condition: not in the protocol, not in its runs
    end = time.monotonic() + 30.0
    while (run_id := c.get(f"/protocols/{pid}", headers=h(op)).json()["blocks"][0]["run_id"]) is None:
        assert time.monotonic() < end
        time.sleep(0.05)
    shown = c.get(f"/runs/{run_id}", headers=h(op)).json()
    assert shown["scenario"]["controller"] == {"blinded": True} and shown["protocol_id"] == pid
    assert c.get(f"/runs/{run_id}", headers=h()).json()["scenario"]["controller"]["kind"] in ("off", "iorac", "transparent")
    assert c.get(f"/protocols/{pid}", headers=h(op)).json()["summary"] is None
    assert c.get(f"/protocols/{pid}/export", headers=h(op)).status_code == 409  # it would show the conditions
    done = wait_for(c, pid, {"complete", "aborted"}, token=op)
    assert done["state"] == "complete", done["reason"]
    # after the end: unblinded for everyone, each block with its run and metrics, the summary
    assert done["blinded"] is False and [b["condition"] for b in done["blocks"]] == order
    assert all(b["state"] in ("completed", "stopped") and b["metrics"]["analysed_s"] > 1.5 for b in done["blocks"])
    red = done["summary"]["reduction_by_condition"]
    assert set(red) == {"passive", "sham"}
    # the controller suppresses tremor; the sham (transparent) does not do so as well
    assert red["passive"]["wfe"] > 0.5
    assert red["sham"]["wfe"] < red["passive"]["wfe"] - 0.2
    runs = [c.get(f"/runs/{b['run_id']}", headers=h(op)).json() for b in done["blocks"]]
    assert [r["protocol_block"] for r in runs] == [0, 1, 2]
    kinds = {"off": "off", "passive": "iorac", "active": "iorac", "sham": "transparent"}
    assert [r["scenario"]["controller"]["kind"] for r in runs] == [kinds[k] for k in order]
    # the whole protocol as a MATLAB file: one struct per block with its condition and channels
    mat = scipy.io.loadmat(io.BytesIO(c.get(f"/protocols/{pid}/export", headers=h(op)).content))
    assert [str(np.asarray(x).ravel()[0]) for x in mat["protocol"]["order"][0, 0].ravel()] == order
    for k, cond in enumerate(order, start=1):
        blk = mat[f"block_{k}"]
        assert blk["condition"][0, 0][0] == cond and int(blk["run_id"][0, 0][0, 0]) == runs[k - 1]["id"]
        assert blk["t_s"][0, 0].shape == (runs[k - 1]["sample_count"], 1)


@pytest.mark.realtime
def test_prompts_pause_resume_and_abort(client: TestClient) -> None:
    c = client
    sid = session(c, "PROTO-2")
    blocks = [
        {"condition": "passive", "duration_s": 4.0, "prompt": "ask the subject to relax the arm"},
        {"condition": "off", "duration_s": 3.0},
        {"condition": "off", "duration_s": 3.0},
    ]
    pid = c.post("/protocols", json={"session_id": sid, "blocks": blocks, "rest_s": 0.5}, headers=h()).json()["id"]
    c.post(f"/protocols/{pid}/start", headers=h())
    p = wait_for(c, pid, {"awaiting_operator"}, 10.0)
    assert p["prompt"] == "ask the subject to relax the arm" and p["blocks"][0]["run_id"] is None
    assert c.post(f"/protocols/{pid}/resume", headers=h()).json()["state"] == "running"  # the operator answers
    end = time.monotonic() + 30.0
    while (first_run := c.get(f"/protocols/{pid}", headers=h()).json()["blocks"][0]["run_id"]) is None:
        assert time.monotonic() < end
        time.sleep(0.05)
    time.sleep(1.0)
    # a pause stops the block under way; it is run again on resume
    assert c.post(f"/protocols/{pid}/pause", headers=h()).json()["state"] == "paused"
    p = wait_for(c, pid, {"paused"})
    end = time.monotonic() + 20.0
    while c.get(f"/runs/{first_run}", headers=h()).json()["state"] != "stopped":
        assert time.monotonic() < end
        time.sleep(0.05)
    end = time.monotonic() + 10.0
    while c.get(f"/protocols/{pid}", headers=h()).json()["blocks"][0]["state"] != "repeat":
        assert time.monotonic() < end
        time.sleep(0.05)
    assert c.post(f"/protocols/{pid}/pause", headers=h()).status_code == 409  # paused already
    assert c.post(f"/protocols/{pid}/resume", headers=h()).json()["state"] == "running"
    # the prompt was answered once: the block runs again at once, on a new run
    end = time.monotonic() + 30.0
    while True:
        b0 = c.get(f"/protocols/{pid}", headers=h()).json()["blocks"][0]
        if b0["run_id"] not in (None, first_run):
            break
        assert time.monotonic() < end
        time.sleep(0.05)
    # wait for block 2 (off), then abort: its run is stopped and the protocol ends aborted
    end = time.monotonic() + 60.0
    while c.get(f"/protocols/{pid}", headers=h()).json()["blocks"][1]["run_id"] is None:
        assert time.monotonic() < end
        time.sleep(0.1)
    p = c.get(f"/protocols/{pid}", headers=h()).json()
    assert p["blocks"][0]["state"] == "completed" and p["blocks"][0]["metrics"] is not None
    c.post(f"/protocols/{pid}/abort", headers=h())
    p = wait_for(c, pid, {"aborted"}, 20.0)
    assert p["reason"] == "aborted by admin" and p["blocks"][2]["state"] == "pending"
    assert c.get("/health").json()["estop_latched"] is None  # an abort is not an E-STOP


@pytest.mark.realtime
def test_an_estop_aborts_the_protocol_and_resume_needs_the_latch_cleared(client: TestClient) -> None:
    c = client
    sid = session(c, "PROTO-3")
    blocks = [{"condition": "active", "duration_s": 20.0}, {"condition": "off", "duration_s": 4.0}]
    pid = c.post("/protocols", json={"session_id": sid, "blocks": blocks, "rest_s": 0}, headers=h()).json()["id"]
    c.post(f"/protocols/{pid}/start", headers=h())
    end = time.monotonic() + 30.0
    while (rid := c.get(f"/protocols/{pid}", headers=h()).json()["blocks"][0]["run_id"]) is None:
        assert time.monotonic() < end
        time.sleep(0.05)
    while c.get(f"/runs/{rid}", headers=h()).json()["state"] != "running":
        assert time.monotonic() < end
        time.sleep(0.05)
    assert c.post(f"/runs/{rid}/estop", json={"reason": "test"}, headers=h()).status_code == 200
    p = wait_for(c, pid, {"aborted"}, 20.0)
    assert p["reason"].startswith(f"block 1: run {rid} aborted") and p["blocks"][0]["state"] == "aborted"
    assert c.get("/health").json()["estop_latched"]["run_id"] == rid  # the protocol never clears it
    time.sleep(1.0)  # ... and, aborted, tries no further block (no run refused for the latch)
    assert [r["id"] for r in c.get(f"/runs?session_id={sid}", headers=h()).json()] == [rid]
    # another protocol cannot start while latched
    other = c.post("/protocols", json={"session_id": sid, "blocks": blocks[1:], "rest_s": 0}, headers=h()).json()["id"]
    r = c.post(f"/protocols/{other}/start", headers=h())
    assert r.status_code == 409 and "latched" in r.json()["detail"]


def test_a_restart_leaves_a_live_protocol_interrupted(db_url: str) -> None:
    # a protocol the database holds as running, its block 2 under way (a crash left it so)
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        sid = session(c, "PROTO-4")
        body = {"session_id": sid, "blocks": [{"condition": "off", "duration_s": 4.0}] * 3, "rest_s": 0}
        pid = c.post("/protocols", json=body, headers=h()).json()["id"]
    eng = make_engine(db_url)
    with Session(eng) as s:
        p = s.get(Protocol, pid)
        assert p is not None
        p.state, p.next_block = ProtocolState.RUNNING, 1
        p.blocks = [{**p.blocks[0], "state": "completed"}, {**p.blocks[1], "state": "running"}, p.blocks[2]]
        s.add(p)
        s.commit()
    ex = ProtocolExecutor(eng, RunSupervisor(eng), mode="sim")
    assert ex.reconciled == [pid]
    p2 = ex.status(pid)[0]
    assert p2.state == ProtocolState.INTERRUPTED and p2.reason == "the service restarted during block 2"
    assert [b["state"] for b in p2.blocks] == ["completed", "failed", "pending"] and p2.next_block == 1
    eng.dispose()
