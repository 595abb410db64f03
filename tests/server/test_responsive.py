"""The service stays responsive while the engine worker holds its core (SCHED_FIFO where
permitted): `tawe serve` in its own process, a running engine, requests from four threads and a
live telemetry socket at once. Nothing here is timed: every request must be answered, the
engine's heartbeat must hold (no trip), and every cycle must be stored."""

from __future__ import annotations

import json
import os
import threading
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from server.client import LabClient
from server.process import started_service
from tawe_lab.protocols import SHARED_HOST_SAFETY

pytestmark = pytest.mark.realtime

TOKEN = "responsive-admin-token"
REQUESTS_PER_THREAD = 150


def test_the_service_answers_while_the_engine_holds_its_core() -> None:
    scenario: dict[str, Any] = {
        "run": {"duration_s": 600.0, "seed": 5},
        "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
        "controller": {"kind": "iorac", "exo_on_s": 0.5},
        "safety": dict(SHARED_HOST_SAFETY),
    }
    with started_service(TOKEN) as svc, LabClient(svc.url, TOKEN) as lab:
        ses = lab.create_session(lab.create_subject("RESP-1", kind="bench")["id"])
        rid = lab.create_run(ses["id"], scenario)["id"]
        lab.arm(rid)
        lab.start(rid)
        health = httpx.get(f"{svc.url}/health").json()
        sch = health["engine_scheduling"]
        if len(os.sched_getaffinity(0)) > 1:  # the engine has a core of its own; the service may use the others
            assert len(sch["cpus"]) == 1 and set(os.sched_getaffinity(svc.process.pid)) - set(sch["cpus"])
        statuses: list[int] = []
        lock = threading.Lock()

        def hammer(path: str) -> None:
            with httpx.Client(base_url=svc.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0) as c:
                got = [c.get(path).status_code for _ in range(REQUESTS_PER_THREAD)]
            with lock:
                statuses.extend(got)

        paths = ("/health", f"/runs/{rid}", f"/runs/{rid}/events", "/subjects")
        threads = [threading.Thread(target=hammer, args=(p,)) for p in paths]
        for t in threads:
            t.start()
        port = svc.url.rsplit(":", 1)[1]
        with connect(f"ws://127.0.0.1:{port}/ws/runs/{rid}/telemetry?hz=30", open_timeout=30) as ws:
            ws.send(json.dumps({"token": TOKEN}))
            cycles = [json.loads(ws.recv(timeout=30))["frame"]["cycle"] for _ in range(60)]
        for t in threads:
            t.join(120.0)
        assert statuses == [200] * (REQUESTS_PER_THREAD * len(paths))
        assert cycles == sorted(cycles) and cycles[-1] > cycles[0]  # live frames all along
        run = lab.run(rid)
        assert run["state"] == "running", run["reason"]  # the heartbeat held: no trip under the requests
        ended = lab.stop(rid)
        assert ended["state"] == "stopped" and ended["timing"]["samples_dropped"] == 0
        assert ended["sample_count"] == ended["timing"]["cycles"]  # every cycle stored
