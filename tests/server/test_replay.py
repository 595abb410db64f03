"""Replay through the service (POST /runs/{id}/replay, server.replays) and `tawe replay`: a run
recorded by a real engine worker on the wall clock (its periods jitter) replays to within 1e-9
with its own parameters; with another VME the estimate differs and the WKI does not."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import Settings, create_app
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tests.support.service import local_client

pytestmark = pytest.mark.realtime  # an engine worker records the run
ADMIN = "replay-admin-token"
ROOT = Path(__file__).resolve().parents[2]
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 3.0, "seed": 4},
    "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
    "controller": {"kind": "iorac", "active": True, "exo_on_s": 0.5},
    "safety": dict(SHARED_HOST_SAFETY),
}


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h() -> dict[str, str]:
    return {"Authorization": f"Bearer {ADMIN}"}


def final(c: TestClient, rid: int, timeout_s: float = 120.0) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    while not (r := c.get(f"/runs/{rid}", headers=h()).json())["final"]:
        assert time.monotonic() < end, r
        time.sleep(0.1)
    return dict(r)


def test_a_recorded_run_replays_exactly_and_a_changed_vme_differs(client: TestClient, db_url: str) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "REPLAY-1", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()
    rid = c.post("/runs", json={"session_id": ses["id"], "scenario": SCENARIO}, headers=h()).json()["id"]
    assert c.post(f"/runs/{rid}/replay", headers=h()).status_code == 409  # still live
    c.post(f"/runs/{rid}/arm", headers=h())
    c.post(f"/runs/{rid}/start", headers=h())
    orig = final(c, rid)
    assert orig["state"] == "completed" and orig["sample_count"] > 500
    assert c.post("/runs/99999/replay", headers=h()).status_code == 404
    # the run's own parameters: its outputs again
    r = c.post(f"/runs/{rid}/replay", headers=h())
    assert r.status_code == 201 and r.json()["replay_of"] == rid and r.json()["mode"] == "replay"
    same = final(c, r.json()["id"])
    assert same["state"] == "completed", same["reason"]
    assert same["sample_count"] == orig["sample_count"] and same["timing"]["cycles"] == orig["sample_count"]
    assert same["timing"]["equal_within_1e9"] is True, same["timing"]["max_abs_diff"]
    assert max(same["timing"]["max_abs_diff"].values()) <= 1e-9
    # another VME: the estimate, the reference and the torques move; the inputs and the WKI do not
    ps = c.post("/parameter-sets", json={"name": "vme-iir", "values": {"vme.kind": "iir"}}, headers=h()).json()
    other = final(c, c.post(f"/runs/{rid}/replay", json={"parameter_set_id": ps["id"]}, headers=h()).json()["id"])
    d = other["timing"]["max_abs_diff"]
    assert other["timing"]["equal_within_1e9"] is False
    assert d["rho_rad"] == 0.0 and d["wki_xi_a1"] == 0.0 and d["y_vol_rad"] > 1e-4 and d["u_out_nm"] > 1e-4
    # the replay's samples are there to overlay: the truth copied, the outputs its own
    a = c.get(f"/runs/{rid}/samples?every=50", headers=h()).json()
    b = c.get(f"/runs/{other['id']}/samples?every=50", headers=h()).json()
    assert a["columns"] == b["columns"] and len(a["rows"]) == len(b["rows"])
    k = a["columns"].index("sim_rho_true_rad[0]")
    assert [x[k] for x in a["rows"]] == [x[k] for x in b["rows"]]
    # and from the command line, on the same database
    out = subprocess.run(
        [sys.executable, "-m", "tawe_cli", "replay", str(rid), "--db", db_url],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["replay_of"] == rid and doc["equal_within_1e9"] is True and doc["cycles"] == orig["sample_count"]
    assert set(doc) == {
        "run_id", "replay_of", "parameter_set_id", "parameters", "tolerance", "cycles", "wall_s",
        "max_abs_diff", "equal_within_1e9", "live_parameter_changes",
    }  # fmt: skip
