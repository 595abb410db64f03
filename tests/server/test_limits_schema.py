"""Every limit and parameter field at the service's entry points (/safety-limits,
/parameter-sets, /runs): bad input is a 422 that names the field in ``loc`` and nothing is stored;
a run's limits are a version of its session's subject, recorded with the run (DESIGN.md §6)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.app import Settings, create_app
from tawe_engine.safety import SafetyLimits
from tawe_engine.schema import Spec, specs
from tests.support.bad_values import SECTIONS, field_cases
from tests.support.service import local_client

ADMIN = "admin-token-for-limits-tests"
H = {"Authorization": f"Bearer {ADMIN}", "Content-Type": "application/json"}


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def post(c: TestClient, path: str, body: dict[str, Any]) -> Any:
    """POST with NaN and infinity written as JSON's non-standard literals (as a careless client
    or Python's json module would send them): the service must refuse them, not store them."""
    return c.post(path, content=json.dumps(body, allow_nan=True), headers=H)


def subject(c: TestClient, code: str) -> int:
    r = post(c, "/subjects", {"code": code, "kind": "bench"})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_every_bad_limit_is_refused_by_name_and_nothing_is_stored(client: TestClient) -> None:
    c = client
    sid = subject(c, "LIM-1")
    for name, bad in field_cases(SafetyLimits):
        r = post(c, "/safety-limits", {"subject_id": sid, "limits": {name: bad}})
        assert r.status_code == 422, (name, bad, r.text)
        locs = [e["loc"] for e in r.json()["detail"]]
        assert any(loc[:3] == ["body", "limits", name] for loc in locs), (name, bad, locs)
    assert c.get(f"/safety-limits?subject_id={sid}", headers=H).json() == []


@pytest.mark.parametrize("section", list(SECTIONS))
def test_every_bad_parameter_is_refused_by_key_and_nothing_is_stored(client: TestClient, section: str) -> None:
    c = client
    for name, bad in field_cases(SECTIONS[section]):
        key = f"{section}.{name}"
        r = post(c, "/parameter-sets", {"name": "p", "values": {key: bad}})
        assert r.status_code == 422, (key, bad, r.text)
        assert r.json()["detail"][0]["loc"] == ["body", "values", key], (key, bad, r.json())
    assert c.get("/parameter-sets", headers=H).json() == []


def _accepts(s: Spec, v: float | int) -> bool:
    """The declaration's verdict on a scalar, computed here from the Spec alone."""
    if isinstance(v, float) and (not math.isfinite(v) or s.kind == "int"):
        return False
    x = float(v)
    if s.lo is not None and (x <= s.lo if s.lo_open else x < s.lo):
        return False
    return not (s.hi is not None and (x >= s.hi if s.hi_open else x > s.hi))


SCALARS = [(n, s) for n, s in specs(SafetyLimits).items() if not s.shape]


@settings(max_examples=200, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    field=st.sampled_from(SCALARS),
    value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**12), 10**12), st.floats(-5.0, 60.0)),
)
def test_a_limit_is_stored_exactly_when_its_declaration_allows_it(
    client: TestClient, field: tuple[str, Spec], value: float | int
) -> None:
    name, s = field
    c = client
    sid = int(c.get("/subjects", headers=H).json()[0]["id"]) if c.get("/subjects", headers=H).json() else subject(c, "LIM-P")
    r = post(c, "/safety-limits", {"subject_id": sid, "limits": {name: value}})
    if _accepts(s, value):
        assert r.status_code == 201, (name, value, r.text)
        stored = r.json()["limits"][name]
        assert stored == value and type(stored) is (int if s.kind == "int" else float)
    else:
        assert r.status_code == 422, (name, value, r.text)
        assert r.json()["detail"][0]["loc"][:3] == ["body", "limits", name]


def _session(c: TestClient, sid: int) -> int:
    r = post(c, "/sessions", {"subject_id": sid})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


SCENARIO = {"run": {"duration_s": 10.0}, "controller": {"kind": "off"}}


@pytest.mark.realtime  # its runs start engine workers
def test_a_run_uses_a_version_of_its_own_subject_and_records_it(client: TestClient) -> None:
    c = client
    a, b = subject(c, "LIM-A"), subject(c, "LIM-B")
    ses_a = _session(c, a)
    # no version yet: the scenario's [safety] apply, and the run says so
    r0 = post(c, "/runs", {"session_id": ses_a, "scenario": SCENARIO})
    assert r0.status_code == 201, r0.text
    assert r0.json()["safety_limits_id"] is None
    assert r0.json()["snapshot"]["safety_limits"] == {"source": "scenario", "id": None, "version": None, "subject_id": a}
    post(c, f"/runs/{r0.json()['id']}/stop", {})
    v1 = post(c, "/safety-limits", {"subject_id": a, "limits": {"torque_max_nm": 1.5}}).json()
    v2 = post(c, "/safety-limits", {"subject_id": a, "limits": {"torque_max_nm": 0.8, "overrun_limit": 25}}).json()
    other = post(c, "/safety-limits", {"subject_id": b, "limits": {"torque_max_nm": 2.0}}).json()
    # another subject's version is refused, by name
    r = post(c, "/runs", {"session_id": ses_a, "scenario": SCENARIO, "safety_limits_id": other["id"]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "safety_limits_id"]
    assert "belong to subject" in r.json()["detail"][0]["msg"]
    # none named: the subject's latest version applies, whatever the scenario says
    sc = {**SCENARIO, "safety": {"torque_max_nm": 2.0}}
    r = post(c, "/runs", {"session_id": ses_a, "scenario": sc})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["safety_limits_id"] == v2["id"]
    assert run["snapshot"]["safety_limits"] == {"source": "subject", "id": v2["id"], "version": 2, "subject_id": a}
    assert run["scenario"]["safety"]["torque_max_nm"] == 0.8 and run["scenario"]["safety"]["overrun_limit"] == 25
    post(c, f"/runs/{run['id']}/stop", {})
    # an older version of the same subject may be named
    r = post(c, "/runs", {"session_id": ses_a, "scenario": SCENARIO, "safety_limits_id": v1["id"]})
    assert r.status_code == 201 and r.json()["scenario"]["safety"]["torque_max_nm"] == 1.5
    post(c, f"/runs/{r.json()['id']}/stop", {})


def test_cross_field_rules_name_a_field_too(client: TestClient) -> None:
    c = client
    sid = subject(c, "LIM-X")
    r = post(c, "/safety-limits", {"subject_id": sid, "limits": {"rom_soft_rad": [[-1.6, 1.0], [-0.5, 0.4]]}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "limits", "rom_soft_rad"]
    r = post(
        c,
        "/safety-limits",
        {"subject_id": sid, "limits": {"rom_soft_rad": [[-1.3, 1.0], [-0.5, 0.4]], "rom_hard_rad": [[-1.2, 1.4], [-0.7, 0.5]]}},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "limits", "rom_soft_rad", 0]
    assert c.get(f"/safety-limits?subject_id={sid}", headers=H).json() == []


def test_a_stored_version_that_no_longer_validates_is_never_run(client: TestClient) -> None:
    """A version stored before a bound was tightened (here a hard ROM beyond today's workspace
    ceiling) is refused when a run would use it, with a message that says what to do."""
    from sqlmodel import Session

    from db.models import SafetyLimitsSet

    c = client
    sid = subject(c, "LIM-OLD")
    old = SafetyLimits().as_dict() | {"rom_hard_rad": [[-1.6, 1.6], [-0.8, 0.6]]}
    with Session(c.app.state.db) as db:  # type: ignore[attr-defined]
        db.add(SafetyLimitsSet(subject_id=sid, version=1, limits=old))
        db.commit()
    r = post(c, "/runs", {"session_id": _session(c, sid), "scenario": SCENARIO})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "safety_limits_id"]
    assert (
        "no longer passes validation" in r.json()["detail"][0]["msg"] and "record a new version" in r.json()["detail"][0]["msg"]
    )
    assert c.get("/runs", headers=H).json() == []


SHAPED = {"controller.fb_gain": 0.421, "controller.fb_peak_q": 1.36, "controller.fb_peak_gain_db": 17.28}


def test_a_feedback_shaping_without_margin_is_refused_before_any_engine_starts(client: TestClient) -> None:
    """docs/control.md "Shaping the feedback": the engine refuses a shaping whose nominal loop keeps
    under 3 dB of gain margin. A parameter set is checked when it is created, and a scenario when its
    run is created (a 422 naming the field, not a worker's traceback)."""
    c = client
    ok = c.post("/parameter-sets", json={"name": "quiet", "values": {**SHAPED, "controller.fb_peak_hz": 4.79}}, headers=H)
    assert ok.status_code == 201, ok.text
    r = c.post("/parameter-sets", json={"name": "loud", "values": {**SHAPED, "controller.fb_peak_hz": 8.0}}, headers=H)
    assert r.status_code == 422
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "values", "controller.fb_peak_gain_db"] and "leaves the wfe loop unstable" in d["msg"]
    ses = c.post("/sessions", json={"subject_id": subject(c, "SH-1")}, headers=H).json()
    sc = {"run": {"duration_s": 10.0}, "controller": {"kind": "iorac", **{k.split(".")[1]: v for k, v in SHAPED.items()}}}
    sc["controller"]["fb_peak_hz"] = 7.0
    r = c.post("/runs", json={"session_id": ses["id"], "scenario": sc}, headers=H)
    assert r.status_code == 422
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "scenario", "controller", "fb_peak_gain_db"] and "a gain margin of 2.1 dB" in d["msg"]
    assert not [run for run in c.get("/runs", headers=H).json() if run["session_id"] == ses["id"]]  # nothing stored
