"""The pre-session checklist as an arm gate (issue #24, server/checklist.py): a person's run is
not armed until the five items hold for its session (the device self-test passed, straps and
fit, skin, E-STOP tested, subject briefed) or an admin has overridden it, with a reason kept in
the audit log. The self-test rows here are written as the self-test process writes them; the real
self-test run from the API (and the page), holding the devices while it runs, is walked in
tests/web/test_dashboard.py's clinical session, and its checks are tests/tawe_cli's."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, col, select

from db.models import AuditLog, SelfTest
from server.app import Settings, create_app
from server.auth import issue_token
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tests.support.clinical import tremor_run
from tests.support.service import CONSENT, local_client

pytestmark = pytest.mark.realtime  # runs are armed: real engine workers on the wall clock

ADMIN = "checklist-admin-token"
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 30.0, "seed": 3},
    "controller": {"kind": "iorac", "exo_on_s": 0.5},
    "safety": dict(SHARED_HOST_SAFETY),
}
MANUAL = ("straps_fit", "skin", "estop_tested", "briefed")
ALL_LABELS = ["device self-test passed", "straps and fit checked", "skin checked", "E-STOP tested", "subject briefed"]


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def person_session(c: TestClient, code: str, token: str = ADMIN) -> int:
    subj = c.post("/subjects", json={"code": code, "consent": CONSENT}, headers=h(token)).json()
    return int(c.post("/sessions", json={"subject_id": subj["id"]}, headers=h(token)).json()["id"])


def self_test_row(c: TestClient, session_id: int, state: str, problems: list[str] | None = None) -> None:
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        s.add(SelfTest(session_id=session_id, state=state, started_by="admin", problems=problems or []))
        s.commit()


def stop(c: TestClient, run_id: int) -> None:
    assert c.post(f"/runs/{run_id}/stop", headers=h()).status_code == 200
    c.app.state.supervisor.wait_settled(run_id, 15.0)  # type: ignore[attr-defined]


def test_a_persons_run_is_armed_only_once_every_item_holds(client: TestClient) -> None:
    c = client
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    ses = person_session(c, "ET-CL-1", op)
    got = c.get(f"/sessions/{ses}/checklist", headers=h(op)).json()
    assert got["required"] and not got["complete"] and not got["armable"] and got["missing"] == ALL_LABELS
    run = c.post("/runs", json={"session_id": ses, "scenario": SCENARIO}, headers=h(op)).json()  # consent: created
    r = c.post(f"/runs/{run['id']}/arm", headers=h(op))
    assert r.status_code == 409
    assert r.json()["detail"] == (
        f"the pre-session checklist of session {ses} is incomplete ({', '.join(ALL_LABELS)}): complete it on the"
        f" session's page (or an admin overrides it: POST /sessions/{ses}/checklist/override)"
    )
    # ticked one by one, with who did it; an unknown item is a 422, the self-test cannot be ticked
    for item in MANUAL:
        r = c.put(f"/sessions/{ses}/checklist/{item}", json={"note": f"{item} fine"}, headers=h(op))
        assert r.status_code == 200, r.text
    assert c.put(f"/sessions/{ses}/checklist/selftest", json={}, headers=h(op)).status_code == 422
    assert c.put(f"/sessions/{ses}/checklist/coffee", json={}, headers=h(op)).status_code == 422
    got = c.get(f"/sessions/{ses}/checklist", headers=h(op)).json()
    assert got["missing"] == ["device self-test passed"]
    assert {i["item"]: (i["done"], i["by"], i["note"]) for i in got["items"]}["skin"] == (True, "olga", "skin fine")
    # a failed self-test does not count; the newest one is what counts
    self_test_row(c, ses, "failed", ["3 servo bus cycles failed"])
    got = c.get(f"/sessions/{ses}/checklist", headers=h(op)).json()
    assert got["missing"] == ["device self-test passed"] and "3 servo bus cycles failed" in got["items"][0]["note"]
    assert c.post(f"/runs/{run['id']}/arm", headers=h(op)).status_code == 409
    self_test_row(c, ses, "passed")
    got = c.get(f"/sessions/{ses}/checklist", headers=h(op)).json()
    assert got["complete"] and got["armable"] and got["missing"] == [] and got["override"] is None
    r = c.post(f"/runs/{run['id']}/arm", headers=h(op))
    assert r.status_code == 200 and r.json()["state"] == "armed", r.text
    stop(c, run["id"])
    # a tick taken back: the next run is refused again, naming it
    c.put(f"/sessions/{ses}/checklist/skin", json={"done": False, "note": "red mark under the distal strap"}, headers=h(op))
    run2 = c.post("/runs", json={"session_id": ses, "scenario": SCENARIO}, headers=h(op)).json()
    r = c.post(f"/runs/{run2['id']}/arm", headers=h(op))
    assert r.status_code == 409 and "incomplete (skin checked)" in r.json()["detail"]
    stop(c, run2["id"])
    # the ticks were audited with what they did
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        details = [a.detail for a in s.exec(select(AuditLog).where(col(AuditLog.path).contains("/checklist/"))).all()]
    assert f"checklist of session {ses}: skin checked taken back" in details


def test_an_admin_override_lets_the_session_arm_and_is_audited(client: TestClient) -> None:
    c = client
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    ses = person_session(c, "ET-CL-2")
    c.put(f"/sessions/{ses}/checklist/briefed", json={}, headers=h(op))
    reason = {"reason": "self-test rig at the workshop; device checked by the engineer this morning"}
    assert c.post(f"/sessions/{ses}/checklist/override", json=reason, headers=h(op)).status_code == 403  # admins only
    r = c.post(f"/sessions/{ses}/checklist/override", json={"reason": "because"}, headers=h())
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "reason"]  # a reason worth the name
    r = c.post(f"/sessions/{ses}/checklist/override", json=reason, headers=h())
    assert r.status_code == 200
    got = r.json()
    assert got["armable"] and not got["complete"] and got["override"]["note"] == reason["reason"]
    assert got["override"]["by"] == "admin"
    run = c.post("/runs", json={"session_id": ses, "scenario": SCENARIO}, headers=h(op)).json()
    r = c.post(f"/runs/{run['id']}/arm", headers=h(op))
    assert r.status_code == 200 and r.json()["state"] == "armed"
    stop(c, run["id"])
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        entry = s.exec(select(AuditLog).where(col(AuditLog.path) == f"/sessions/{ses}/checklist/override")).all()
    assert [(a.status, a.user) for a in entry] == [(403, "olga"), (422, "admin"), (200, "admin")]
    assert entry[-1].detail == (
        f"checklist of session {ses} overridden by 'admin' with device self-test passed, straps and fit checked, skin"
        f" checked, E-STOP tested missing: {reason['reason']}"
    )
    # withdrawn: the gate holds again, for a protocol's start too
    assert not c.request("DELETE", f"/sessions/{ses}/checklist/override", headers=h()).json()["armable"]
    p = c.post("/protocols", json={"session_id": ses, "blocks": [{"condition": "passive", "duration_s": 5.0}]}, headers=h(op))
    r = c.post(f"/protocols/{p.json()['id']}/start", headers=h(op))
    assert r.status_code == 409 and r.json()["detail"].startswith(f"the pre-session checklist of session {ses} is incomplete")


def test_the_active_term_is_armed_only_after_a_passed_actuator_check(client: TestClient) -> None:
    """A complete checklist arms a passive run; a run with the BMFLC on (``controller.active``)
    also needs the session's actuator check passed (server/actuator_check.py), and a protocol
    with an active block is refused at its start for want of it."""
    c = client
    ses = person_session(c, "ET-CL-AC")
    for item in MANUAL:
        c.put(f"/sessions/{ses}/checklist/{item}", json={}, headers=h())
    self_test_row(c, ses, "passed")
    active_sc = {**SCENARIO, "controller": {**SCENARIO["controller"], "active": True}}
    run = c.post("/runs", json={"session_id": ses, "scenario": active_sc}, headers=h()).json()
    r = c.post(f"/runs/{run['id']}/arm", headers=h())
    assert r.status_code == 409 and r.json()["detail"].startswith(
        f"the actuator check of session {ses} has not passed (none has been made): record the subject at rest with"
        " the exoskeleton on (passive)"
    )
    stop(c, run["id"])
    passive = c.post("/runs", json={"session_id": ses, "scenario": SCENARIO}, headers=h()).json()
    assert c.post(f"/runs/{passive['id']}/arm", headers=h()).json()["state"] == "armed"  # passive: not gated
    stop(c, passive["id"])
    p = c.post("/protocols", json={"session_id": ses, "blocks": [{"condition": "off", "duration_s": 5.0},
                                                                 {"condition": "active", "duration_s": 5.0}]}, headers=h())  # fmt: skip
    r = c.post(f"/protocols/{p.json()['id']}/start", headers=h())
    assert r.status_code == 409 and r.json()["detail"].startswith(f"the actuator check of session {ses} has not passed")
    # the rest recordings, off and with the exoskeleton on, and the check: now the active run arms
    tremor_run(c, ses, "off", (2.0, 1.0), seed=11)
    on = tremor_run(c, ses, "iorac", (0.6, 0.4), seed=12)
    r = c.post(f"/sessions/{ses}/actuator-checks", json={"run_id": on}, headers=h())
    assert r.status_code == 201 and r.json()["passed"], r.text
    run = c.post("/runs", json={"session_id": ses, "scenario": active_sc}, headers=h()).json()
    r = c.post(f"/runs/{run['id']}/arm", headers=h())
    assert r.status_code == 200 and r.json()["state"] == "armed", r.text
    stop(c, run["id"])


def test_a_bench_subject_needs_no_checklist(client: TestClient) -> None:
    c = client
    subj = c.post("/subjects", json={"code": "RIG-CL", "kind": "bench"}, headers=h()).json()
    ses = c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"]
    got = c.get(f"/sessions/{ses}/checklist", headers=h()).json()
    assert not got["required"] and got["armable"] and not got["complete"]
    run = c.post("/runs", json={"session_id": ses, "scenario": SCENARIO}, headers=h()).json()
    assert c.post(f"/runs/{run['id']}/arm", headers=h()).json()["state"] == "armed"
    stop(c, run["id"])
    assert c.get("/sessions/999/checklist", headers=h()).status_code == 404
