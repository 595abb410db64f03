"""The E-STOP relay (server.estop_relay): tickets, who may connect, and an E-STOP that stops the
live engine and ends its run through the service."""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect
from websockets.sync.connection import Connection as WsConnection

from db.models import AuditLog
from server.app import Settings, create_app
from server.auth import issue_token
from server.estop_relay import ESTOP_RELAY_PRIORITY, TICKET_TTL_S, EstopRelay
from server.tickets import Tickets
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tawe_lab.sim import engine_for_scenario
from tests.support.service import local_client

SL = TELEMETRY.slices
ORIGIN = "http://127.0.0.1:8000"
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 60.0, "seed": 3},
    "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
    "controller": {"kind": "iorac", "exo_on_s": 0.5},
    "safety": dict(SHARED_HOST_SAFETY),  # the e-stop is under test, not this VM's stalls
}


def test_tickets_name_their_holder_and_cannot_be_forged_or_reused_late() -> None:
    t = Tickets(b"k" * 32, ttl_s=60.0)
    tk = t.mint("alice", now=1000.0)
    assert t.verify(tk, now=1000.0) == "alice" and t.verify(tk, now=1060.0) == "alice"
    assert t.verify(tk, now=1060.5) is None  # expired
    exp, name, mac = tk.split(".")
    assert t.verify(f"{exp}.mallory.{mac}", now=1000.0) is None  # another name under the same MAC
    assert t.verify(f"{int(exp) + 3600}.{name}.{mac}", now=1000.0) is None  # a later expiry
    assert Tickets(b"x" * 32, TICKET_TTL_S).verify(tk, now=1000.0) is None  # another service's secret
    for bad in ("", "alice", "1.2", "..", f"x.{name}.{mac}", f"{exp}..{mac}"):
        assert t.verify(bad, now=1000.0) is None
    # names may contain dots (the MAC is the last field, the expiry the first)
    assert t.verify(t.mint("dr.who", now=1000.0), now=1000.0) == "dr.who"


def _socket(relay: EstopRelay, ticket: str | None, origin: str | None = ORIGIN, port: int | None = None) -> ClientConnection:
    q = f"?ticket={ticket}" if ticket is not None else ""
    url = f"ws://127.0.0.1:{port or relay.port}/{q}"
    return connect(url, origin=origin, open_timeout=10)  # type: ignore[arg-type]


def _ask(ws: WsConnection, run_id: int | None = None) -> dict[str, Any]:
    ws.send(json.dumps({"estop": run_id, "reason": "test"}))
    return dict(json.loads(ws.recv(timeout=10)))


@pytest.mark.realtime  # an engine worker on the wall clock
def test_the_relay_stops_the_live_engine_and_only_for_a_ticket_holder() -> None:
    got: list[dict[str, Any]] = []
    relay = EstopRelay("127.0.0.1", (ORIGIN,), got.append)
    relay.start()
    w: EngineWorker | None = None
    try:
        assert relay.process is not None and relay.port > 0
        pid = relay.process.pid
        if os.geteuid() == 0:  # SCHED_FIFO permitted here: above the service, below the engine
            assert os.sched_getscheduler(pid) == os.SCHED_FIFO
            assert os.sched_getparam(pid).sched_priority == ESTOP_RELAY_PRIORITY == 75
        # who may connect: a valid ticket, from the service's own origin or none
        for ticket, origin, status in (
            (None, ORIGIN, 401),
            ("123.alice.00", ORIGIN, 401),
            (Tickets(b"z" * 32, TICKET_TTL_S).mint("alice"), ORIGIN, 401),
            (relay.tickets.mint("alice"), "http://evil.example", 403),
        ):
            with pytest.raises(InvalidStatus) as err:
                _socket(relay, ticket, origin)
            assert err.value.response.status_code == status
        with _socket(relay, relay.tickets.mint("alice"), origin=None) as ws:
            assert _ask(ws) == {"ok": False, "error": "no engine is running"}
            ws.send("not json")
            assert json.loads(ws.recv(timeout=10))["ok"] is False
        assert got == []

        w = EngineWorker(functools.partial(engine_for_scenario, SCENARIO), WorkerConfig())
        w.start()
        assert w.ring is not None and w.process is not None and w.process.pid is not None
        rd = w.ring.reader()
        w.wait_until_healthy()
        w.command("arm")
        w.command("start")
        relay.engine(7, w.process.pid)
        with _socket(relay, relay.tickets.mint("alice")) as ws:
            time.sleep(0.3)
            before = time.time() * 1e3
            ack = _ask(ws, run_id=99)  # whatever run the page shows: the live engine stops
            assert ack["ok"] is True and ack["run_id"] == 7
            assert before <= ack["received_epoch_ms"] <= ack["sent_epoch_ms"] <= time.time() * 1e3
            rows = np.empty((0, TELEMETRY.width))
            end = time.monotonic() + 2.0
            while time.monotonic() < end and not np.any(rows[:, SL["engine_state"]] == EngineState.ESTOP.value):
                new, _ = rd.read()
                rows = np.vstack([rows, new])
                time.sleep(0.01)
            state = rows[:, SL["engine_state"]][:, 0]
            assert EngineState.RUNNING.value in state and state[-1] == EngineState.ESTOP.value
            tripped = int(np.argmax(state == EngineState.ESTOP.value))
            assert np.all(state[tripped:] == EngineState.ESTOP.value)
            assert np.all(rows[tripped:, SL["torque_enabled"]] == 0.0) and np.all(rows[tripped:, SL["u_out_nm"]] == 0.0)
            # the loop goes on (the run is ended by the service); a later e-stop answers with the
            # instant the relay's one made the engine safe
            assert w.alive
            later = w.estop("the service's own")
            assert ack["sent_epoch_ms"] / 1e3 <= later["safe_epoch"] < time.time() and later["state"] == "estop"
            trips = [e for e in w.events() if e["kind"] == "trip"]
            assert trips and trips[0]["values"]["reason"].startswith("E-STOP relay")
            end = time.monotonic() + 5.0
            while not got and time.monotonic() < end:
                time.sleep(0.01)
            assert got == [{**{k: ack[k] for k in ("run_id", "received_epoch_ms", "sent_epoch_ms")}, "by": "alice",
                            "reason": "test", "asked_run_id": 99}]  # fmt: skip
            w.stop()
            assert _ask(ws) == {"ok": False, "error": "no engine is running"}  # it has ended: nothing to stop
    finally:
        if w is not None:
            w.kill()
        relay.stop()
    assert relay.process is not None and not relay.process.is_alive()


ADMIN = "relay-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    app = create_app(Settings(db_url=db_url, admin_token=ADMIN, estop_relay=True))
    with local_client(app) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.mark.realtime
def test_a_relayed_estop_ends_the_run_aborted_latched_and_audited(client: TestClient) -> None:
    c = client
    assert c.get("/health").json()["estop_relay"] is True
    viewer = issue_token(c.app.state.db, "watcher", "viewer")  # type: ignore[attr-defined]
    assert c.get("/estop-relay", headers=h(viewer)).status_code == 403
    assert c.get("/estop-relay").status_code == 401
    info = c.get("/estop-relay", headers=h()).json()
    assert info["expires_in_s"] == 60.0 and info["url"].startswith("ws://")
    relay: EstopRelay = c.app.state.estop_relay  # type: ignore[attr-defined]
    port = urlsplit(info["url"]).port  # the test client's host name is not a real one
    assert port == relay.port and relay.tickets.verify(info["ticket"]) == "1:admin"  # token 1, TAWE_ADMIN_TOKEN

    subj = c.post("/subjects", json={"code": "RELAY-1", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()
    rid = c.post("/runs", json={"session_id": ses["id"], "scenario": SCENARIO}, headers=h()).json()["id"]
    assert c.post(f"/runs/{rid}/arm", headers=h()).json()["state"] == "armed"
    assert c.post(f"/runs/{rid}/start", headers=h()).json()["state"] == "running"
    with _socket(relay, info["ticket"], port=port) as ws:
        ack = _ask(ws, rid)
    assert ack["ok"] is True and ack["run_id"] == rid
    end = time.monotonic() + 15.0
    while c.get(f"/runs/{rid}", headers=h()).json()["state"] != "aborted" and time.monotonic() < end:
        time.sleep(0.05)
    run = c.get(f"/runs/{rid}", headers=h()).json()
    assert run["state"] == "aborted" and run["reason"] == "e-stop by admin: test"
    assert c.get("/health").json()["estop_latched"] == {"run_id": rid, "reason": run["reason"]}
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        audit = s.exec(select(AuditLog).where(AuditLog.method == "WS")).all()
    assert [(a.user, a.path, a.status) for a in audit] == [("admin", f"/estop-relay (run {rid})", 200)]
    # the page's own request, which follows the relay's message, finds the run ended: no 409,
    # and the instant the engine was safe
    again = c.post(f"/runs/{rid}/estop", json={"reason": "dashboard"}, headers=h())
    assert again.status_code == 200 and again.json()["state"] == "aborted"
    safe_ms = float(again.headers["X-TAWE-Safe-At-Epoch-Ms"])
    assert ack["sent_epoch_ms"] <= safe_ms <= ack["sent_epoch_ms"] + 1000.0
    # the relay no longer aims at the ended run's worker
    with _socket(relay, relay.tickets.mint("admin"), port=port) as ws:
        assert _ask(ws) == {"ok": False, "error": "no engine is running"}


@pytest.mark.realtime  # the relay process
def test_revoking_a_token_closes_its_relay_socket_within_a_second(client: TestClient) -> None:
    c = client
    relay: EstopRelay = c.app.state.estop_relay  # type: ignore[attr-defined]
    op = issue_token(c.app.state.db, "nurse.r", "operator", label="relay test")  # type: ignore[attr-defined]
    other = issue_token(c.app.state.db, "nurse.s", "operator", label="relay test")  # type: ignore[attr-defined]
    tid = c.get("/me", headers=h(op)).json()["token_id"]
    port = urlsplit(c.get("/estop-relay", headers=h(op)).json()["url"]).port
    with (
        _socket(relay, c.get("/estop-relay", headers=h(op)).json()["ticket"], port=port) as mine,
        _socket(relay, c.get("/estop-relay", headers=h(other)).json()["ticket"], port=port) as theirs,
    ):
        assert _ask(mine) == {"ok": False, "error": "no engine is running"}  # open and answering
        end = time.monotonic() + 5.0
        while tid not in relay.open_tokens() and time.monotonic() < end:
            time.sleep(0.02)
        assert relay.open_tokens().get(tid) == 1
        t0 = time.monotonic()
        assert c.post(f"/tokens/{tid}/revoke", headers=h()).status_code == 200
        with pytest.raises(ConnectionClosed) as closed:
            mine.recv(timeout=5.0)
        took = time.monotonic() - t0
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
        assert took < 1.0, f"closed {took:.2f} s after the revoke"
        assert _ask(theirs) == {"ok": False, "error": "no engine is running"}  # another token's stays
    end = time.monotonic() + 5.0
    while relay.open_tokens() and time.monotonic() < end:
        time.sleep(0.02)
    assert relay.open_tokens() == {}
