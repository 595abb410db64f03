"""What a crash of the service leaves (issue #22): at the next start, runs left live become
failed (reason: service restarted); one left armed or running sets the E-STOP latch, and nothing
moves until an admin clears it. Once in-process over a database holding such runs, once for real:
`tawe serve` killed with SIGKILL during a protocol's block, then started again on the same
database."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session, select

from db.engine import init_db, make_engine
from db.models import Event, Run, RunState, Subject
from db.models import Session as LabSession
from server.process import started_service
from server.supervisor import RunSupervisor
from tawe_lab.protocols import SHARED_HOST_SAFETY


def _runs(db_url: str, states: list[RunState]) -> list[int]:
    eng = make_engine(db_url)
    init_db(eng)
    with Session(eng) as s:
        subj = Subject(code="R-1")
        s.add(subj)
        s.commit()
        ses = LabSession(subject_id=subj.id or 0)
        s.add(ses)
        s.commit()
        ids = []
        for st in states:
            r = Run(session_id=ses.id or 0, scenario={}, state=st)
            s.add(r)
            s.commit()
            ids.append(r.id or 0)
    eng.dispose()
    return ids


def test_live_runs_left_by_a_crash_fail_and_armed_or_running_ones_latch(db_url: str) -> None:
    created, armed, running, done = _runs(db_url, [RunState.CREATED, RunState.ARMED, RunState.RUNNING, RunState.COMPLETED])
    eng = make_engine(db_url)
    sup = RunSupervisor(eng)
    assert sup.reconciled == [
        {"run_id": created, "was": "created"},
        {"run_id": armed, "was": "armed"},
        {"run_id": running, "was": "running"},
    ]
    with Session(eng) as s:
        got = {r.id: (r.state, r.reason) for r in s.exec(select(Run)).all()}
        latches = [(e.run_id, e.kind, e.cause) for e in s.exec(select(Event)).all()]
    assert got[created] == (RunState.FAILED, "service restarted while the run was created")
    assert got[armed] == (RunState.FAILED, "service restarted while the run was armed")
    assert got[running] == (RunState.FAILED, "service restarted while the run was running")
    assert got[done][0] == RunState.COMPLETED  # an ended run is left as it was
    assert latches == [(armed, "latch", "service restarted"), (running, "latch", "service restarted")]
    # the newest latching run holds the latch; a new run is refused until an admin clears it
    assert sup.latched == {"run_id": running, "reason": "service restarted while the run was running"}
    sup.clear_estop(running, by="admin")
    assert sup.latched is None
    # and a second start finds nothing to do, the latch stays cleared
    again = RunSupervisor(eng)
    assert again.reconciled == [] and again.latched is None
    eng.dispose()


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.realtime  # the service, its engine worker and its relay
def test_a_service_killed_during_a_protocol_leaves_it_interrupted_until_an_operator_resumes(tmp_path: Path) -> None:
    """Issue #22's acceptance: SIGKILL during a protocol's block; after the restart the block's run
    is failed, the latch set, the protocol interrupted; resuming needs the latch cleared and an
    operator, and runs the cut block again."""
    token = "restart-protocol-admin"
    db_url = f"sqlite:///{tmp_path / 'lab.db'}"
    auth = {"Authorization": f"Bearer {token}"}
    with started_service(token, db_url=db_url) as svc:
        c = httpx.Client(base_url=svc.url, headers=auth, timeout=30.0)
        subj = c.post("/subjects", json={"code": "KILL-P", "kind": "bench"}).json()
        c.post("/safety-limits", json={"subject_id": subj["id"], "limits": dict(SHARED_HOST_SAFETY)})
        ses = c.post("/sessions", json={"subject_id": subj["id"]}).json()
        blocks = [{"condition": "passive", "duration_s": 60.0}, {"condition": "off", "duration_s": 5.0}]
        pid = c.post("/protocols", json={"session_id": ses["id"], "blocks": blocks, "rest_s": 0}).json()["id"]
        c.post(f"/protocols/{pid}/start")
        end = time.monotonic() + 30.0
        while (rid := c.get(f"/protocols/{pid}").json()["blocks"][0]["run_id"]) is None or c.get(f"/runs/{rid}").json()[
            "state"
        ] != "running":
            assert time.monotonic() < end
            time.sleep(0.1)
        workers = _children(svc.process.pid)
        assert workers, "the service has an engine worker"
        svc.process.send_signal(signal.SIGKILL)  # the service dies; nothing of it says goodbye
        svc.process.wait(10)
        c.close()
        # its engine worker notices the missing heartbeat and ends on its own (torque off first)
        end = time.monotonic() + 20.0
        while any(_alive(p) for p in workers) and time.monotonic() < end:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "an engine worker outlived its service"
    with started_service(token, db_url=db_url) as svc:
        c = httpx.Client(base_url=svc.url, headers=auth, timeout=30.0)
        run = c.get(f"/runs/{rid}").json()
        assert run["state"] == "failed" and run["reason"] == "service restarted while the run was running"
        assert c.get("/health").json()["estop_latched"]["run_id"] == rid
        p = c.get(f"/protocols/{pid}").json()
        assert p["state"] == "interrupted" and p["blocks"][0]["state"] == "failed" and p["next_block"] == 0
        r = c.post(f"/protocols/{pid}/resume")
        assert r.status_code == 409 and "latched" in r.json()["detail"]  # never re-arms by itself, nor while latched
        viewer = c.post("/users", json={"name": "v.iewer", "role": "viewer"}).json()
        vtok = c.post("/tokens", json={"user_id": viewer["id"]}).json()["token"]
        assert c.post(f"/protocols/{pid}/resume", headers={"Authorization": f"Bearer {vtok}"}).status_code == 403
        assert c.post(f"/runs/{rid}/clear-estop").status_code == 200
        assert c.post(f"/protocols/{pid}/resume").json()["state"] == "running"
        end = time.monotonic() + 30.0
        while (again := c.get(f"/protocols/{pid}").json()["blocks"][0]["run_id"]) in (None, rid):
            assert time.monotonic() < end
            time.sleep(0.1)
        assert again != rid  # the cut block runs again, on a new run
        c.post(f"/protocols/{pid}/abort")
        c.close()
