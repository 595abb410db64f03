"""The actuator check and the range-of-motion test (issue #24; server/actuator_check.py,
server/rom.py), on runs stored as a finished run leaves them (tests/support/clinical.py): the
power ratio and its verdict, the refusals that say why, and a ROM proposal accepted as the
subject's next safety-limits version. The arm gate on a live engine is in test_checklist.py."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from db.models import Subject
from server.actuator_check import actuator_refusal
from server.app import Settings, create_app
from tests.support.clinical import tremor_run
from tests.support.service import CONSENT, local_client

ADMIN = "checks-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h() -> dict[str, str]:
    return {"Authorization": f"Bearer {ADMIN}"}


def person_session(c: TestClient, code: str) -> tuple[int, int]:
    subj = c.post("/subjects", json={"code": code, "consent": CONSENT}, headers=h()).json()
    return subj["id"], int(c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"])


def test_the_actuator_check_compares_tremor_band_power_at_rest(client: TestClient) -> None:
    c = client
    _, ses = person_session(c, "ET-AC-1")
    url = f"/sessions/{ses}/actuator-checks"
    # nothing to compare yet: an on run with no off recording before it; an off run itself
    on_first = tremor_run(c, ses, "iorac", (1.0, 1.0), seed=1)
    r = c.post(url, json={"run_id": on_first}, headers=h())
    assert r.status_code == 409 and "no exo-off rest recording of the subject before run" in r.json()["detail"]
    off = tremor_run(c, ses, "off", (2.0, 1.0), seed=2)
    r = c.post(url, json={"run_id": off}, headers=h())
    assert r.status_code == 409 and "has the controller off" in r.json()["detail"]
    active = tremor_run(c, ses, "iorac", (0.2, 0.2), seed=3, active=True)
    r = c.post(url, json={"run_id": active}, headers=h())
    assert r.status_code == 409 and "with the active term" in r.json()["detail"]
    assert "none has been made" in (actuator_refusal(Session(c.app.state.db), ses) or "")  # type: ignore[attr-defined]

    # quiet: the exoskeleton halves the tremor → power ratio (1/2)² on WFE, (0.5/1)² on RUD
    quiet = tremor_run(c, ses, "iorac", (1.0, 0.5), seed=4)
    r = c.post(url, json={"run_id": quiet}, headers=h())
    assert r.status_code == 201, r.text
    got = r.json()
    assert got["passed"] and got["off_run_id"] == off and got["max_ratio"] == 1.0
    assert got["ratio"] == pytest.approx([0.25, 0.25], rel=0.02)
    assert got["message"].startswith("no oscillation added: 3-12 Hz power WFE ×0.25, RUD ×0.25")
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        assert actuator_refusal(s, ses) is None

    # a device that oscillates: WFE 1.5× the off amplitude → 2.25× the power; the newest check decides
    shaky = tremor_run(c, ses, "transparent", (3.0, 1.0), seed=5)
    r = c.post(url, json={"run_id": shaky, "off_run_id": off}, headers=h())
    assert r.status_code == 201 and not r.json()["passed"]
    assert r.json()["message"].startswith("the exoskeleton adds oscillation at rest: 3-12 Hz power WFE ×2.2")
    assert "RUD" not in r.json()["message"].split("recording")[0]  # RUD is not over
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        why = actuator_refusal(s, ses)
    assert why is not None and why.startswith(f"the actuator check of session {ses} has not passed (the last one failed: ")
    # the threshold is the lab's: 2.5 lets the same run pass
    r = c.post(url, json={"run_id": shaky, "max_ratio": 2.5}, headers=h())
    assert r.status_code == 201 and r.json()["passed"]
    assert [x["passed"] for x in c.get(url, headers=h()).json()] == [True, False, True]
    # bad input: another session's run, a ratio out of range
    _, other = person_session(c, "ET-AC-2")
    assert c.post(f"/sessions/{other}/actuator-checks", json={"run_id": quiet}, headers=h()).status_code == 409
    assert c.post(url, json={"run_id": quiet, "max_ratio": 0}, headers=h()).status_code == 422
    assert c.post("/sessions/999/actuator-checks", json={"run_id": quiet}, headers=h()).status_code == 404


def test_a_bench_subject_needs_no_actuator_check(client: TestClient) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "BENCH-AC", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"]
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        assert s.get(Subject, subj["id"]).kind == "bench"  # type: ignore[union-attr]
        assert actuator_refusal(s, ses) is None


def test_a_rom_proposal_from_a_transparent_run_is_accepted_as_the_next_limits_version(client: TestClient) -> None:
    c = client
    sid, ses = person_session(c, "ET-ROM-1")
    v1 = c.post("/safety-limits", json={"subject_id": sid, "limits": {"torque_max_nm": 1.2}}, headers=h()).json()
    sweep = ((-50.0, 40.0), (-20.0, 15.0))
    rom = tremor_run(c, ses, "transparent", (1.0, 0.5), seed=6, seconds=32.0, sweep_deg=sweep)
    r = c.get(f"/runs/{rom}/rom?margin_deg=5", headers=h())
    assert r.status_code == 200, r.text
    p = r.json()
    for j in range(2):  # the observed range: the sweep and the tremor's crest at its ends
        amp = (1.0, 0.5)[j]
        assert p["observed_deg"][j][0] == pytest.approx(sweep[j][0] - amp, abs=0.6)
        assert p["observed_deg"][j][1] == pytest.approx(sweep[j][1] + amp, abs=0.6)
        assert p["soft_deg"][j] == p["observed_deg"][j]
        assert p["hard_deg"][j] == pytest.approx([p["observed_deg"][j][0] - 5, p["observed_deg"][j][1] + 5], abs=0.01)
    assert p["current"]["version"] == 1 and p["current"]["id"] == v1["id"]
    assert len(p["plot"]["t_s"]) <= 1600 and len(p["plot"]["wfe_deg"]) == len(p["plot"]["t_s"])
    # a wide margin meets the workspace: radial deviation's hard limit stops at its 30°
    wide = c.get(f"/runs/{rom}/rom?margin_deg=20", headers=h()).json()
    assert wide["hard_deg"][1] == [pytest.approx(p["observed_deg"][1][0] - 20, abs=0.01), 30.0]
    assert wide["soft_deg"][1] == p["observed_deg"][1]
    # accepted, adjusted by the clinician (2° tighter on WFE flexion): the next version keeps the rest
    soft = [[math.radians(p["soft_deg"][0][0] + 2), p["soft_rad"][0][1]], p["soft_rad"][1]]
    limits = {**v1["limits"], "rom_soft_rad": soft, "rom_hard_rad": p["hard_rad"]}
    v2 = c.post("/safety-limits", json={"subject_id": sid, "limits": limits}, headers=h())
    assert v2.status_code == 201, v2.text
    assert v2.json()["version"] == 2 and v2.json()["limits"]["torque_max_nm"] == 1.2
    np.testing.assert_allclose(v2.json()["limits"]["rom_soft_rad"], soft)

    # refusals: a run under a controller that shapes the motion; a run that did not move
    shaped = tremor_run(c, ses, "iorac", (1.0, 0.5), seed=7, sweep_deg=sweep)
    r = c.get(f"/runs/{shaped}/rom", headers=h())
    assert (
        r.status_code == 409
        and "ran the controller iorac: a ROM test is a run with the exoskeleton transparent" in r.json()["detail"]
    )
    still = tremor_run(c, ses, "transparent", (1.0, 0.5), seed=8)
    r = c.get(f"/runs/{still}/rom", headers=h())
    assert r.status_code == 409 and "WFE moved through" in r.json()["detail"] and "° only: a ROM test needs" in r.json()["detail"]
    assert c.get(f"/runs/{rom}/rom?margin_deg=25", headers=h()).status_code == 422
