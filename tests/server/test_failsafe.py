"""Issue #21 with a live engine: a revoked token's telemetry socket closes, and the E-STOP holds
whatever the database does (torque off, latched in memory, 200, the record stored later)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.exc import OperationalError
from starlette.websockets import WebSocketDisconnect

from server.app import Settings, create_app
from server.auth import issue_token
from server.recorder import RunRecorder
from server.supervisor import RunSupervisor
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tests.support.service import local_client

pytestmark = pytest.mark.realtime

ADMIN = "failsafe-admin-token"
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 60.0, "seed": 6},
    "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
    "controller": {"kind": "iorac", "exo_on_s": 0.5},
    "safety": dict(SHARED_HOST_SAFETY),
}


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def running(c: TestClient) -> int:
    subj = c.post("/subjects", json={"code": f"FS{time.monotonic_ns() % 10**9}", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()
    rid = int(c.post("/runs", json={"session_id": ses["id"], "scenario": SCENARIO}, headers=h()).json()["id"])
    assert c.post(f"/runs/{rid}/arm", headers=h()).json()["state"] == "armed"
    assert c.post(f"/runs/{rid}/start", headers=h()).json()["state"] == "running"
    return rid


def test_revoking_a_token_closes_its_telemetry_socket(client: TestClient) -> None:
    c = client
    rid = running(c)
    tok = issue_token(c.app.state.db, "watcher", "viewer")  # type: ignore[attr-defined]
    tid = c.get("/tokens", headers=h(tok)).json()[0]["id"]
    with c.websocket_connect(f"/ws/runs/{rid}/telemetry?hz=20") as ws:
        ws.send_json({"token": tok})
        assert ws.receive_json()["active"] is True
        assert c.post(f"/tokens/{tid}/revoke", headers=h()).status_code == 200
        frames = 0
        with pytest.raises(WebSocketDisconnect) as err:
            while True:  # frames already on their way, then the close (a frame is 50 ms apart)
                ws.receive_json()
                frames += 1
                assert frames < 40, "the socket stayed open two seconds after the revoke"
        assert err.value.code == 4401
    assert c.post(f"/runs/{rid}/stop", headers=h()).json()["state"] == "stopped"


def test_the_estop_holds_when_the_database_fails(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    c = client
    rid = running(c)
    sup: RunSupervisor = c.app.state.supervisor  # type: ignore[attr-defined]
    worker = sup.active.worker  # type: ignore[union-attr]
    time.sleep(0.3)

    def down(*_a: Any, **_k: Any) -> Any:
        raise OperationalError("UPDATE run", {}, Exception("database is locked"))

    real_update = RunSupervisor._update_run
    monkeypatch.setattr(RunSupervisor, "_update_run", down)
    monkeypatch.setattr(RunRecorder, "drain", down)
    monkeypatch.setattr("server.app._store", down)  # the audit log too
    monkeypatch.setattr("server.routers.runs._command", down)
    r = c.post(f"/runs/{rid}/estop", json={"reason": "db down"}, headers=h())
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["state"] == "aborted" and body["final"] is False and "database did not answer" in body["detail"]
    assert float(r.headers["X-TAWE-Safe-At-Epoch-Ms"]) > 0
    assert sup.latched == {"run_id": rid, "reason": "e-stop by admin: db down"}  # in memory at once
    assert c.get("/health").json()["estop_latched"]["run_id"] == rid
    assert not worker.alive and worker.tripped is not None and worker.tripped.cause == "estop"  # stopped, torque off
    # the database answers again: the run's end is stored by the retry
    monkeypatch.setattr(RunSupervisor, "_update_run", real_update)
    end = time.monotonic() + 10.0
    while time.monotonic() < end and c.get(f"/runs/{rid}", headers=h()).json()["state"] != "aborted":
        time.sleep(0.1)
    run = c.get(f"/runs/{rid}", headers=h()).json()
    assert run["state"] == "aborted" and run["final"] is True and "database failed" in run["reason"]


@pytest.mark.realtime  # an engine worker on the wall clock
def test_an_estop_of_a_run_that_just_failed_answers_when_it_was_safe(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """The writer fails, so the run ends failed by itself (its worker stopped); the operator's
    E-STOP, a moment later, finds it ended and still says since when the engine has been safe."""
    c = client
    rid = running(c)
    sup: RunSupervisor = c.app.state.supervisor  # type: ignore[attr-defined]
    act = sup.active
    assert act is not None

    def down(*_a: Any, **_k: Any) -> Any:
        raise OperationalError("INSERT samplechunk", {}, Exception("disk I/O error"))

    monkeypatch.setattr(RunRecorder, "drain", down)
    end = time.monotonic() + 20.0
    while not act.settled.is_set():
        assert time.monotonic() < end
        time.sleep(0.05)
    monkeypatch.undo()
    before = time.time() * 1e3
    r = c.post(f"/runs/{rid}/estop", json={"reason": "late"}, headers=h())
    assert r.status_code == 200 and r.json()["state"] == "failed"
    assert float(r.headers["X-TAWE-Safe-At-Epoch-Ms"]) <= before  # safe before the e-stop was sent
