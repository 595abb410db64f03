"""The lab service end to end with a fresh SQLite database per test and the real engine worker
on the simulated plant (server/, db/)."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select
from starlette.websockets import WebSocketDisconnect

from db.models import AuditLog
from server.app import Settings, create_app
from server.auth import issue_token
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tests.support.service import local_client

pytestmark = pytest.mark.realtime  # the service runs real engine workers on the wall clock

ADMIN = "admin-token-for-tests"
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 60.0, "seed": 4},
    "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
    "controller": {"kind": "iorac", "exo_on_s": 0.5},
    # the lifecycle is under test here, not the 100 ms heartbeat or the 5-miss overrun limit
    # (tests/tawe_engine/runtime): this VM stalls whole processes for 20-120 ms now and then
    # (docs/engine.md)
    "safety": dict(SHARED_HOST_SAFETY),
}


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    app = create_app(Settings(db_url=db_url, admin_token=ADMIN))
    with local_client(app) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def new_run(c: TestClient, scenario: dict[str, Any] | None = None) -> dict[str, Any]:
    subj = c.post("/subjects", json={"code": f"S{time.monotonic_ns() % 10**9}", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()
    r = c.post("/runs", json={"session_id": ses["id"], "scenario": scenario or SCENARIO}, headers=h())
    assert r.status_code == 201, r.text
    return dict(r.json())


def wait_for(pred: Any, timeout: float = 10.0) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError("condition not reached")


def test_minimal_contract_and_every_sample_exported(client: TestClient) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "P-001", "kind": "bench"}, headers=h())
    assert subj.status_code == 201 and "id" in subj.json()
    ses = c.post("/sessions", json={"subject_id": subj.json()["id"]}, headers=h()).json()
    run = c.post("/runs", json={"session_id": ses["id"], "scenario": SCENARIO}, headers=h()).json()
    assert run["state"] == "created" and run["created_by"] == "admin" and run["final"] is False
    rid = run["id"]
    assert c.post(f"/runs/{rid}/arm", headers=h()).json()["state"] == "armed"
    assert c.post(f"/runs/{rid}/start", headers=h()).json()["state"] == "running"
    assert c.post(f"/runs/{rid}/markers", json={"label": "block 1"}, headers=h()).status_code == 201
    wait_for(lambda: c.get(f"/runs/{rid}", headers=h()).json()["sample_count"] > 250)
    stopped = c.post(f"/runs/{rid}/stop", headers=h()).json()
    assert stopped["state"] == "stopped" and stopped["ended_at"] is not None and stopped["final"] is True
    assert c.post(f"/runs/{rid}/stop", headers=h()).json() == stopped  # idempotent
    n = stopped["sample_count"]
    assert n > 250
    csv = c.get(f"/runs/{rid}/export?format=csv", headers=h())
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().split("\n")
    assert lines[0].split(",") == TELEMETRY.column_names()
    assert len(lines) == 1 + n  # one header line, one line per sample
    cycles = [float(x.split(",")[1]) for x in lines[1:]]
    assert cycles == sorted(cycles) and cycles[-1] - cycles[0] == n - 1  # none lost, none twice
    pq_resp = c.get(f"/runs/{rid}/export?format=parquet", headers=h())
    assert pq_resp.status_code == 200
    import io

    import pyarrow.parquet as pq

    table = pq.read_table(io.BytesIO(pq_resp.content))
    assert table.num_rows == n and table.column_names == TELEMETRY.column_names()
    assert table.column("cycle").to_pylist() == cycles
    ev = c.get(f"/runs/{rid}/events", headers=h()).json()
    kinds = [(e["kind"], e["cause"]) for e in ev]
    assert ("command", "arm") in kinds and ("command", "start") in kinds and ("marker", "block 1") in kinds
    part = c.get(f"/runs/{rid}/samples?start=10&stop=110&every=10", headers=h()).json()
    assert len(part["rows"]) == 10 and part["columns"] == TELEMETRY.column_names()
    assert part["rows"][1][1] - part["rows"][0][1] == 10
    refused = c.post(f"/runs/{rid}/start", headers=h())
    assert (refused.status_code == 409 and "not the engine's active run" in refused.json()["detail"]) or "stopped" in refused.text
    # a run recorded with another telemetry layout is refused, not exported under wrong column names
    from sqlmodel import Session as DbS

    from db.models import Run

    with DbS(c.app.state.db) as db:  # type: ignore[attr-defined]
        row = db.get(Run, rid)
        assert row is not None and row.layout_signature == TELEMETRY.signature
        row.layout_signature = "0123456789abcdef"
        db.add(row)
        db.commit()
    for url in (f"/runs/{rid}/export?format=csv", f"/runs/{rid}/samples"):
        r = c.get(url, headers=h())
        assert r.status_code == 409 and "telemetry layout 0123456789abcdef" in r.json()["detail"]


def test_estop_aborts_with_the_reason(client: TestClient) -> None:
    c = client
    rid = new_run(c)["id"]
    c.post(f"/runs/{rid}/arm", headers=h())
    c.post(f"/runs/{rid}/start", headers=h())
    time.sleep(0.5)
    viewer = issue_token(c.app.state.db, "watcher", "viewer")  # type: ignore[attr-defined]
    assert c.post(f"/runs/{rid}/estop", headers=h(viewer)).status_code == 403
    assert c.post(f"/runs/{rid}/estop", headers=h("not-a-token")).status_code == 401
    assert c.post("/runs/999/estop", headers=h()).status_code == 404
    sent_at = time.time()
    resp = c.post(f"/runs/{rid}/estop", json={"reason": "patient asked"}, headers=h())
    assert resp.status_code == 200, (
        resp.text,
        c.get(f"/runs/{rid}", headers=h()).json(),
        c.get(f"/runs/{rid}/events", headers=h()).json(),
    )
    r = resp.json()
    assert r["state"] == "aborted" and "patient asked" in r["reason"]
    # received -> the engine's cycle that switched torque off -> this response, on one clock
    recv, safe = (float(resp.headers[f"X-TAWE-{k}-At-Epoch-Ms"]) / 1e3 for k in ("Received", "Safe"))
    assert sent_at - 0.001 <= recv <= safe <= time.time() and float(resp.headers["X-TAWE-After-Safe-Ms"]) >= 0.0
    ev = c.get(f"/runs/{rid}/events", headers=h()).json()
    assert any(e["kind"] == "trip" and e["cause"] == "estop" for e in ev)
    rows = c.get(f"/runs/{rid}/samples", headers=h()).json()["rows"]
    i_state = TELEMETRY.column_names().index("engine_state")
    i_torque = TELEMETRY.column_names().index("torque_enabled")
    assert rows[-1][i_state] == 3.0 and rows[-1][i_torque] == 0.0  # the last recorded cycle is safe
    assert c.post(f"/runs/{rid}/start", headers=h()).status_code == 409
    again = c.post(f"/runs/{rid}/estop", headers=h())  # idempotent
    assert again.status_code == 200 and again.json()["state"] == "aborted" and again.json()["reason"] == r["reason"]
    assert c.post(f"/runs/{rid}/stop", headers=h()).json()["state"] == "aborted"


def test_the_estop_is_latched_until_an_admin_clears_it(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, admin_token=ADMIN))
    with local_client(app) as c:
        first = new_run(c)
        rid = first["id"]
        c.post(f"/runs/{rid}/estop", json={"reason": "test"}, headers=h())
        r = c.post("/runs", json={"session_id": first["session_id"], "scenario": SCENARIO}, headers=h())
        assert r.status_code == 409 and f"E-STOP latched by run {rid}" in r.json()["detail"]
        assert c.get("/health").json()["estop_latched"]["run_id"] == rid
        operator = issue_token(app.state.db, "nurse", "operator")
        assert c.post(f"/runs/{rid}/clear-estop", headers=h(operator)).status_code == 403
    # the latch survives a restart of the service
    app = create_app(Settings(db_url=db_url, admin_token=ADMIN))
    with local_client(app) as c:
        assert c.get("/health").json()["estop_latched"] == {"run_id": rid, "reason": "e-stop by admin: test"}
        cleared = c.post(f"/runs/{rid}/clear-estop", headers=h())
        assert cleared.status_code == 200 and cleared.json()["state"] == "aborted"
        ev = c.get(f"/runs/{rid}/events", headers=h()).json()
        assert ev[-1]["kind"] == "command" and ev[-1]["cause"] == "clear_estop" and ev[-1]["values"] == {"by": "admin"}
        assert c.get("/health").json()["estop_latched"] is None
        assert c.post(f"/runs/{rid}/clear-estop", headers=h()).status_code == 200  # idempotent
        nxt = c.post("/runs", json={"session_id": first["session_id"], "scenario": SCENARIO}, headers=h())
        assert nxt.status_code == 201, nxt.text
        c.post(f"/runs/{nxt.json()['id']}/stop", headers=h())


def test_roles_and_audit(client: TestClient) -> None:
    c = client
    db = c.app.state.db  # type: ignore[attr-defined]
    viewer = issue_token(db, "vera", "viewer")
    operator = issue_token(db, "otto", "operator")
    assert c.get("/subjects").status_code == 401
    assert c.get("/subjects", headers=h("nope")).status_code == 401
    assert c.get("/subjects", headers=h(viewer)).status_code == 200
    r = c.post("/subjects", json={"code": "V-1"}, headers=h(viewer))
    assert r.status_code == 403 and "operator" in r.json()["detail"]
    assert c.post("/subjects", json={"code": "O-1"}, headers=h(operator)).status_code == 201
    assert c.post("/subjects", json={"code": "O-1"}, headers=h(operator)).status_code == 409
    bad = c.post("/subjects", json={"code": "has space"}, headers=h(operator))
    assert bad.status_code == 422
    with Session(db) as s:
        log = s.exec(select(AuditLog)).all()
    entries = [(a.user, a.method, a.path, a.status) for a in log]
    assert entries == [  # every write, refused or not, with the caller
        ("vera", "POST", "/subjects", 403),
        ("otto", "POST", "/subjects", 201),
        ("otto", "POST", "/subjects", 409),
        ("otto", "POST", "/subjects", 422),
    ]


def test_bad_input_gets_a_clear_error(client: TestClient) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "B-1", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()

    def problems(r: Any) -> list[tuple[tuple[Any, ...], str]]:
        """Every 422, ours or pydantic's, has FastAPI's shape: one entry per field."""
        assert r.status_code == 422, r.text
        return [(tuple(e["loc"]), e["msg"]) for e in r.json()["detail"]]

    r = c.post("/runs", json={"session_id": ses["id"], "scenario": {"run": {"duraton_s": 3}, "tremor": [{}]}}, headers=h())
    assert problems(r) == [
        (("body", "scenario", "run", "duraton_s"), "unknown key (check the spelling; see docs/scenario.md)"),
        (("body", "scenario", "tremor", 0, "dof"), "Field required"),
        (("body", "scenario", "tremor", 0, "freq_hz"), "Field required"),
        (("body", "scenario", "tremor", 0, "amplitude_nm"), "Field required"),
    ]
    r = c.post("/runs", json={"session_id": 999, "scenario": {}}, headers=h())
    assert problems(r) == [(("body", "session_id"), "no session 999")]
    r = c.post("/sessions", json={"subject_id": 12345}, headers=h())
    assert problems(r) == [(("body", "subject_id"), "no subject 12345")]
    r = c.post("/safety-limits", json={"subject_id": subj["id"], "limits": {"torque_max_nm": 3.0}}, headers=h())
    [(loc, msg)] = problems(r)
    assert loc == ("body", "limits", "torque_max_nm") and "less than or equal to 2" in msg
    r = c.post("/parameter-sets", json={"name": "g", "values": {"k_chi": [1, 1]}}, headers=h())
    [(loc, msg)] = problems(r)
    assert loc == ("body", "values", "k_chi") and "section.field" in msg


def test_parameter_set_and_limits_apply_and_version(client: TestClient) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "L-1", "kind": "bench"}, headers=h()).json()
    lim = c.post("/safety-limits", json={"subject_id": subj["id"], "limits": {"torque_max_nm": 1.2}}, headers=h()).json()
    lim2 = c.post("/safety-limits", json={"subject_id": subj["id"], "limits": {"torque_max_nm": 1.0}}, headers=h()).json()
    assert (lim["version"], lim2["version"]) == (1, 2)
    cat = {p["key"]: p for p in c.get("/parameter-sets/catalogue", headers=h()).json()}
    assert cat["controller.k_chi"]["live"] is True and cat["wki.model"]["live"] is False
    assert cat["safety.torque_max_nm"]["value"] == 2.0
    # a parameter set is validated by the engine's own checks when it is created
    r = c.post("/parameter-sets", json={"name": "bad", "values": {"wki.model": "huge", "controller.k_chi": [1, 1]}}, headers=h())
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "values", "wki.model"]
    ps = c.post("/parameter-sets", json={"name": "soft", "values": {"controller.k_chi": [0.2, 0.2]}}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()
    run = c.post(
        "/runs",
        json={"session_id": ses["id"], "scenario": SCENARIO, "parameter_set_id": ps["id"], "safety_limits_id": lim2["id"]},
        headers=h(),
    )
    assert run.status_code == 201, run.text
    rid = run.json()["id"]
    assert c.get(f"/parameter-sets/{ps['id']}", headers=h()).json()["locked"] is True
    ev = c.get(f"/runs/{rid}/events", headers=h()).json()
    wait_for(lambda: any(e["kind"] == "parameters" for e in c.get(f"/runs/{rid}/events", headers=h()).json()))
    ev = c.get(f"/runs/{rid}/events", headers=h()).json()
    applied = next(e for e in ev if e["kind"] == "parameters")["values"]
    assert applied["controller.k_chi"] in ("[0.2, 0.2]", "(0.2, 0.2)")
    # the subject's limits version is the run's [safety] (the engine was built with it)
    assert run.json()["scenario"]["safety"]["torque_max_nm"] == 1.0 and run.json()["safety_limits_id"] == lim2["id"]
    c.post(f"/runs/{rid}/stop", headers=h())


def test_one_active_run_and_a_crashed_worker_fails_the_run(client: TestClient) -> None:
    c = client
    first = new_run(c)
    r = c.post("/runs", json={"session_id": first["session_id"], "scenario": SCENARIO}, headers=h())
    assert r.status_code == 409 and "still active" in r.json()["detail"]
    rid = first["id"]
    c.post(f"/runs/{rid}/arm", headers=h())
    c.post(f"/runs/{rid}/start", headers=h())
    wait_for(lambda: c.get(f"/runs/{rid}", headers=h()).json()["sample_count"] > 250)
    sup = c.app.state.supervisor  # type: ignore[attr-defined]
    os.kill(sup.active.worker.process.pid, signal.SIGKILL)
    run = wait_for(lambda: (lambda r: r if r["state"] == "failed" else None)(c.get(f"/runs/{rid}", headers=h()).json()))
    assert "worker died" in run["reason"] and run["sample_count"] >= 250  # samples up to the last flushed chunk kept
    assert c.get(f"/runs/{rid}/export", headers=h()).text.count("\n") == 1 + run["sample_count"]
    assert new_run(c)["state"] == "created"  # a fresh worker for the next run


def test_run_completes_after_its_duration_and_telemetry_streams(client: TestClient) -> None:
    c = client
    sc = dict(SCENARIO, run={"duration_s": 3.0, "seed": 2})
    created = new_run(c, sc)
    rid = created["id"]
    # the run records how its engine is scheduled (SCHED_FIFO where permitted), as /health shows it
    sched = created["snapshot"]["scheduling"]
    assert sched == c.get("/health").json()["engine_scheduling"] and sched["scheduler"] in (
        "fifo",
        "other",
        "idle",
    )  # idle: make test's background passes
    assert set(sched) == {"scheduler", "priority", "niceness", "cpus", "memory_locked", "warnings"}
    with c.websocket_connect(f"/ws/runs/{rid}/telemetry?hz=20") as ws:
        ws.send_json({"token": ADMIN})
        f1 = ws.receive_json()["frame"]
        f2 = ws.receive_json()["frame"]
        assert f2["cycle"] > f1["cycle"]
        live = {"tremor_band_power_rad2", "true_tremor_band_power_rad2", "tremor_peak_hz", "true_tremor_peak_hz"}
        assert set(f1) == {ch.name for ch in TELEMETRY.channels} | live
    c.post(f"/runs/{rid}/arm", headers=h())
    c.post(f"/runs/{rid}/start", headers=h())
    final = ("stopped", "completed", "aborted", "failed")
    run = wait_for(lambda: (lambda r: r if r["state"] in final else None)(c.get(f"/runs/{rid}", headers=h()).json()), 15)
    assert run["state"] == "completed" and "duration" in run["reason"], (
        run["reason"],
        c.get(f"/runs/{rid}/events", headers=h()).json(),
    )
    # the run-history plot: tremor-band power over 1 s windows of the whole run
    tp = c.get(f"/runs/{rid}/tremor?window_s=1", headers=h()).json()
    assert len(tp["t_s"]) == run["sample_count"] // 250 and tp["band_hz"] == [3.0, 12.0]
    true = np.array(tp["true_rad2"], dtype=float)
    assert np.all(true[:, 0] > 10 * true[:, 1])  # the scenario's tremor is on WFE only
    assert c.get(f"/runs/{rid}/tremor?window_s=0.1", headers=h()).status_code == 422
    with c.websocket_connect(f"/ws/runs/{rid}/telemetry") as ws:
        ws.send_json({"token": "wrong"})
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4401
    health = c.get("/health").json()
    assert health["status"] == "ok" and health["active_run"] is None


def test_me_examples_and_schema_for_the_dashboard(client: TestClient) -> None:
    c = client
    assert c.get("/me", headers=h()).json() == {
        "name": "admin",
        "role": "admin",
        "user_id": 1,
        "token_id": 1,
        "session": False,  # TAWE_ADMIN_TOKEN: a script's token, never expiring
        "expires_at": None,
    }
    assert c.get("/me").status_code == 401
    ex = {e["name"]: e for e in c.get("/scenarios/examples", headers=h()).json()}
    assert {"active_fixed", "active_sweep", "passive", "passive_position"} <= set(ex)
    assert ex["passive_position"]["scenario"]["controller"]["kind"] == "servo_position"
    schema = c.get("/scenarios/schema", headers=h()).json()
    assert "servo_position" in schema["$defs"]["ControllerSection"]["properties"]["kind"]["enum"]
    # the dashboard's protocols are the service's own now (/protocols): this endpoint is gone
    assert c.get("/scenarios/protocols", headers=h()).status_code == 404
    ui = c.get("/", follow_redirects=True)
    assert ui.status_code == 200 and 'data-testid="estop"' in ui.text and "cdn" not in ui.text.lower()
