"""Subjects as a clinic keeps them (issue #24): a pseudonymous profile, consent on file before any
run, the subject's data exported whole, and withdrawal that leaves nothing but the audit entry.
The runs here are rows written directly (no engine): what is under test is the data, not the
loop."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, col, func, select

from db.models import (
    ActuatorCheck,
    AuditLog,
    ChecklistEntry,
    Consent,
    Event,
    Protocol,
    Run,
    RunState,
    SafetyLimitsSet,
    SampleChunk,
    ScaleRating,
    SelfTest,
    Subject,
)
from db.models import Session as LabSession
from db.samples import ChunkWriter
from server.app import Settings, create_app
from server.auth import issue_token
from tawe_engine.telemetry import TELEMETRY
from tests.support.service import CONSENT, local_client

ADMIN = "subjects-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def operator(c: TestClient) -> str:
    db = c.app.state.db  # type: ignore[attr-defined]
    return issue_token(db, "olga", "operator")


def stored_run(
    c: TestClient, session_id: int, n: int, *, seed: int, state: RunState = RunState.COMPLETED
) -> tuple[int, np.ndarray]:
    """A run row of ``session_id`` with ``n`` samples, two events and ``state``, as a finished
    run leaves them."""
    db = c.app.state.db  # type: ignore[attr-defined]
    with Session(db) as s:
        run = Run(session_id=session_id, scenario={"run": {"duration_s": n / 250.0}}, state=state, sample_count=n)
        s.add(run)
        s.commit()
        s.refresh(run)
        rid = run.id or 0
        s.add(Event(run_id=rid, t_s=0.5, kind="state", cause="start", values={"by": "olga"}))
        s.add(Event(run_id=rid, t_s=1.5, kind="marker", cause="postural", values={}))
        s.commit()
    rows = np.random.default_rng(seed).normal(size=(n, TELEMETRY.width))
    cyc = TELEMETRY.slices["cycle"].start
    rows[:, cyc] = np.arange(n)
    w = ChunkWriter(db, rid, cycle_col=cyc)
    w.add(rows)
    w.flush()
    return rid, rows


def test_a_person_needs_consent_on_file_before_a_run_and_a_bench_subject_does_not(client: TestClient) -> None:
    c, op = client, operator(client)
    r = c.post("/subjects", json={"code": "ET-01", "year_of_birth": 1951, "diagnosis": "essential_tremor", "affected_side": "right"},
               headers=h(op))  # fmt: skip
    assert r.status_code == 201, r.text
    subj = r.json()
    assert (subj["kind"], subj["consent"], subj["sex"], subj["handedness"]) == ("person", None, "undisclosed", "unknown")
    ses = c.post("/sessions", json={"subject_id": subj["id"], "medication_state": "off"}, headers=h(op)).json()
    assert ses["medication_state"] == "off"
    r = c.post("/runs", json={"session_id": ses["id"], "scenario": {}}, headers=h(op))
    assert r.status_code == 409
    assert r.json()["detail"] == (
        f"subject ET-01 has no consent on file: record the signed consent form first (POST /subjects/{subj['id']}/consent,"
        " or the subject's page)"
    )
    # a protocol of that session cannot start either (its first block would be refused)
    p = c.post("/protocols", json={"session_id": ses["id"], "blocks": [{"condition": "off", "duration_s": 5.0}]}, headers=h(op))
    assert p.status_code == 201, p.text
    r = c.post(f"/protocols/{p.json()['id']}/start", headers=h(op))
    assert r.status_code == 409 and "no consent on file" in r.json()["detail"]
    # consent recorded: the subject shows it, and the next one recorded is the one on file
    r = c.post(f"/subjects/{subj['id']}/consent", json={"form_version": "ICF-2.0", "consented_on": "2026-11-30"}, headers=h(op))
    assert r.status_code == 201 and r.json()["recorded_by"] == "olga"
    c.post(f"/subjects/{subj['id']}/consent", json={"form_version": "ICF-2.1", "consented_on": "2026-12-01"}, headers=h(op))
    got = c.get(f"/subjects/{subj['id']}", headers=h(op)).json()
    assert (got["consent"]["form_version"], got["consent"]["consented_on"]) == ("ICF-2.1", "2026-12-01")
    assert [x["form_version"] for x in c.get(f"/subjects/{subj['id']}/consent", headers=h(op)).json()] == ["ICF-2.0", "ICF-2.1"]
    db = c.app.state.db  # type: ignore[attr-defined]
    from server.subject_data import consent_refusal

    with Session(db) as s:
        assert consent_refusal(s, subj["id"]) is None
    # a bench subject (not a person) is an admin's to create, and needs no consent
    bench = {"code": "RIG-A", "kind": "bench"}
    r = c.post("/subjects", json=bench, headers=h(op))
    assert r.status_code == 403 and "admin" in r.json()["detail"]
    made = c.post("/subjects", json=bench, headers=h()).json()
    with Session(db) as s:
        assert consent_refusal(s, made["id"]) is None


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"code": "A-1", "year_of_birth": 1899}, "year_of_birth"),
        ({"code": "A-1", "year_of_birth": 2999}, "year_of_birth"),
        ({"code": "A-1", "diagnosis": "tremor"}, "diagnosis"),
        ({"code": "A-1", "sex": "f"}, "sex"),
        ({"code": "A-1", "kind": "animal"}, "kind"),
        ({"code": "A-1", "consent": {"form_version": "ICF-1", "consented_on": "2999-01-01"}}, "consented_on"),
        ({"code": "A-1", "consent": {"form_version": "", "consented_on": "2026-01-01"}}, "form_version"),
        ({"code": "A-1", "consent": {"form_version": "ICF-1"}}, "consented_on"),
        ({"code": "Jane Doe"}, "code"),
    ],
)
def test_a_bad_profile_or_consent_is_refused_by_field_and_nothing_is_stored(
    client: TestClient, body: dict[str, Any], field: str
) -> None:
    r = client.post("/subjects", json=body, headers=h())
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == field for e in r.json()["detail"]), r.text
    with Session(client.app.state.db) as s:  # type: ignore[attr-defined]
        assert s.exec(select(func.count()).select_from(Subject)).one() == 0
        assert s.exec(select(func.count()).select_from(Consent)).one() == 0


def test_the_export_holds_everything_and_a_withdrawal_leaves_only_the_audit_entry(client: TestClient) -> None:
    c, db = client, client.app.state.db  # type: ignore[attr-defined]
    gone = c.post("/subjects", json={"code": "PD-07", "diagnosis": "parkinsons", "consent": CONSENT}, headers=h()).json()
    kept = c.post("/subjects", json={"code": "PD-08", "consent": CONSENT}, headers=h()).json()
    for sid in (gone["id"], kept["id"]):
        assert c.post("/safety-limits", json={"subject_id": sid, "limits": {"overrun_limit": 25}}, headers=h()).status_code == 201
    ses = [c.post("/sessions", json={"subject_id": gone["id"], "notes": f"visit {k}"}, headers=h()).json()["id"] for k in (1, 2)]
    other = c.post("/sessions", json={"subject_id": kept["id"]}, headers=h()).json()["id"]
    runs = [stored_run(c, ses[0], 700, seed=1), stored_run(c, ses[1], 300, seed=2)]
    kept_run, _ = stored_run(c, other, 100, seed=3)
    live, _ = stored_run(c, ses[1], 10, seed=4, state=RunState.RUNNING)
    # the session's checklist and a self-test are the subject's too
    assert c.put(f"/sessions/{ses[0]}/checklist/skin", json={"note": "no marks"}, headers=h()).status_code == 200
    form = {"scale": "ftm_ul", "timepoint": "before", "scores": {"postural_right": 2}}
    assert c.post(f"/sessions/{ses[1]}/scales", json=form, headers=h()).status_code == 201
    with Session(db) as s:
        s.add(SelfTest(session_id=ses[0], state="passed", started_by="admin", problems=[]))
        # an actuator check points at two of the runs: deleted before them (PostgreSQL keeps the key)
        s.add(
            ActuatorCheck(
                session_id=ses[1], run_id=runs[1][0], off_run_id=runs[0][0], ratio=[0.2, 0.3], max_ratio=1.0, passed=True
            )
        )
        s.commit()

    # a run of theirs not ended: refused, nothing deleted
    r = c.post(f"/subjects/{gone['id']}/withdraw", json={"reason": "asked to"}, headers=h())
    assert r.status_code == 409 and f"run {live} of this subject has not ended" in r.json()["detail"]
    with Session(db) as s:
        s.get(Run, live).state = RunState.STOPPED  # type: ignore[union-attr]
        s.commit()
    # operators may not export or withdraw: it is the whole record
    op = operator(c)
    assert c.get(f"/subjects/{gone['id']}/export", headers=h(op)).status_code == 403
    assert c.post(f"/subjects/{gone['id']}/withdraw", headers=h(op)).status_code == 403

    r = c.get(f"/subjects/{gone['id']}/export", headers=h())
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    assert r.headers["content-disposition"] == 'attachment; filename="subject-PD-07.zip"'
    zf = zipfile.ZipFile(io.BytesIO(r.content))
    doc = json.loads(zf.read("subject.json"))
    assert doc["subject"]["code"] == "PD-07" and doc["subject"]["diagnosis"] == "parkinsons"
    assert [x["form_version"] for x in doc["consents"]] == [CONSENT["form_version"]]
    assert len(doc["safety_limits"]) == 1 and [x["notes"] for x in doc["sessions"]] == ["visit 1", "visit 2"]
    assert [(x["item"], x["note"], x["session_id"]) for x in doc["checklist"]] == [("skin", "no marks", ses[0])]
    assert [x["state"] for x in doc["selftests"]] == ["passed"]
    assert [(x["run_id"], x["passed"]) for x in doc["actuator_checks"]] == [(runs[1][0], True)]
    assert [(x["scale"], x["scores"], x["session_id"]) for x in doc["scales"]] == [("ftm_ul", {"postural_right": 2}, ses[1])]
    assert [x["id"] for x in doc["runs"]] == [runs[0][0], runs[1][0], live]
    assert [e["cause"] for e in doc["runs"][0]["events"]] == ["start", "postural"]
    for (rid, rows), entry in zip(runs, doc["runs"], strict=False):
        assert entry["id"] == rid and entry["samples_file"] == f"runs/run-{rid}.parquet"
        table = pq.read_table(io.BytesIO(zf.read(entry["samples_file"])))
        back = np.column_stack([table.column(n).to_numpy() for n in TELEMETRY.column_names()])
        np.testing.assert_array_equal(back, rows)  # every sample, bit for bit
    assert sorted(zf.namelist()) == sorted(["subject.json", *(f"runs/run-{x}.parquet" for x in (runs[0][0], runs[1][0], live))])

    ids = [rid for rid, _ in runs] + [live]
    with Session(db) as s:
        chunks = len(s.exec(select(SampleChunk).where(col(SampleChunk.run_id).in_(ids))).all())
    assert chunks == 3 + 2 + 1  # 250 rows a chunk
    r = c.post(f"/subjects/{gone['id']}/withdraw", json={"reason": "asked to"}, headers=h())
    assert r.status_code == 200, r.text
    want = {"consents": 1, "safety_limits": 1, "sessions": 2, "protocols": 0, "runs": 3, "sample_chunks": 6, "events": 6}
    want |= {"checklist": 1, "selftests": 1, "scales": 1, "actuator_checks": 1}
    assert r.json() == {"subject_id": gone["id"], "code": "PD-07", "deleted": want}
    assert c.get(f"/subjects/{gone['id']}", headers=h()).status_code == 404
    with Session(db) as s:
        assert s.get(Subject, gone["id"]) is None
        assert not s.exec(select(Consent).where(Consent.subject_id == gone["id"])).all()
        assert not s.exec(select(SafetyLimitsSet).where(SafetyLimitsSet.subject_id == gone["id"])).all()
        assert not s.exec(select(LabSession).where(col(LabSession.id).in_(ses))).all()
        assert not s.exec(select(Protocol).where(col(Protocol.session_id).in_(ses))).all()
        assert not s.exec(select(ChecklistEntry).where(col(ChecklistEntry.session_id).in_(ses))).all()
        assert not s.exec(select(SelfTest).where(col(SelfTest.session_id).in_(ses))).all()
        assert not s.exec(select(ScaleRating).where(col(ScaleRating.session_id).in_(ses))).all()
        assert not s.exec(select(Run).where(col(Run.id).in_(ids))).all()
        assert not s.exec(select(Event).where(col(Event.run_id).in_(ids))).all()
        assert not s.exec(select(SampleChunk).where(col(SampleChunk.run_id).in_(ids))).all()
        # the other subject is untouched
        assert s.get(Subject, kept["id"]) is not None and s.get(Run, kept_run) is not None
        assert len(s.exec(select(SampleChunk).where(SampleChunk.run_id == kept_run)).all()) == 1
        audit = s.exec(select(AuditLog).where(col(AuditLog.path).contains(f"/subjects/{gone['id']}/"))).all()
    entries = {(a.method, a.path.rsplit("/", 1)[1], a.status): a.detail for a in audit}
    assert entries[("GET", "export", 200)] == "subject PD-07 exported: 2 sessions, 3 runs"
    assert entries[("POST", "withdraw", 200)] == (
        "subject PD-07 withdrawn: deleted 1 consents, 1 safety_limits, 2 sessions, 0 protocols, 3 runs, 6 sample_chunks,"
        " 6 events, 1 checklist, 1 selftests, 1 scales, 1 actuator_checks (reason: asked to)"
    )
    assert ("POST", "withdraw", 409) in entries  # the refusal is on record too
