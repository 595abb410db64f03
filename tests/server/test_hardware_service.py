"""The service in hardware mode (``tawe serve --hardware SERVO,BOARD``) against the emulated rig:
a run of the passive position protocol through the REST API, every sample exported."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from experiments.hardware_passive import VM_WATCHDOG_S, _scenario
from server.app import Settings, create_app
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.hardware import hardware_worker_factory
from tawe_lab.rig import Rig, emulated_rig
from tests.support.service import local_client

pytestmark = pytest.mark.realtime  # the service runs real engine workers on the wall clock

ADMIN = "admin-token-for-tests"
H = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture
def rig_and_client(tmp_path: Path) -> Iterator[tuple[Rig, TestClient, dict[str, Any]]]:
    sc = _scenario(120.0)
    with emulated_rig(sc) as rig:
        factory = hardware_worker_factory(rig.servo_port, rig.board_port, watchdog_s=VM_WATCHDOG_S)
        settings = Settings(
            db_url=f"sqlite:///{tmp_path / 'tawe.db'}", admin_token=ADMIN, mode="hardware",
            ports=(rig.servo_port, rig.board_port), worker_factory=factory,
        )  # fmt: skip
        with local_client(create_app(settings)) as c:
            yield rig, c, sc


def test_a_hardware_run_through_the_service(rig_and_client: tuple[Rig, TestClient, dict[str, Any]]) -> None:
    rig, c, sc = rig_and_client
    assert c.get("/health").json()["mode"] == "hardware"
    ports = {d["kind"]: d["port"] for d in c.get("/devices", headers=H).json()["devices"]}
    assert ports == {"servos": rig.servo_port, "sensors": rig.board_port}
    subj = c.post("/subjects", json={"code": "RIG-1", "kind": "bench"}, headers=H).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=H).json()
    run = c.post("/runs", json={"session_id": ses["id"], "scenario": sc}, headers=H).json()
    rid = run["id"]
    deadline = time.monotonic() + 60
    while c.post(f"/runs/{rid}/arm", headers=H).status_code != 200:  # the worker warms up first
        assert time.monotonic() < deadline
        time.sleep(0.5)
    # start needs the first wrist estimate: on a loaded machine the emulated board's first frames
    # may still be on their way when arming succeeds (409 "no wrist estimate yet"): ask again
    while (r := c.post(f"/runs/{rid}/start", headers=H)).status_code == 409 and "no wrist estimate" in r.text:
        assert time.monotonic() < deadline
        time.sleep(0.2)
    started = r.json()
    assert started.get("state") == "running", (started, c.get(f"/runs/{rid}/events", headers=H).json())
    # 500 more stored samples (2 s of running), however long this VM takes: counts, not a clock
    while c.get(f"/runs/{rid}", headers=H).json()["sample_count"] < started["sample_count"] + 500:
        assert time.monotonic() < deadline + 60
        time.sleep(0.2)
    stopped = c.post(f"/runs/{rid}/stop", headers=H).json()
    assert stopped["state"] == "stopped", stopped
    lines = c.get(f"/runs/{rid}/export?format=csv", headers=H).text.strip().split("\n")
    cols = lines[0].split(",")
    assert cols == TELEMETRY.column_names() and len(lines) == 1 + stopped["sample_count"] > 500
    k_state, k_goal = cols.index("engine_state"), cols.index("servo_goal_rad[0]")
    running = [ln.split(",") for ln in lines[1:] if float(ln.split(",")[k_state]) == 2.0]
    assert len(running) > 300 and all(v[k_goal] != "nan" for v in running)  # goals written every running cycle
    kinds = [(e["kind"], e["cause"]) for e in c.get(f"/runs/{rid}/events", headers=H).json()]
    assert ("command", "start") in kinds and not [k for k in kinds if k[0] == "trip"]
