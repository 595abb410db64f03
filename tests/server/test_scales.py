"""Clinical scales entered for a session (issue #24, server/scales.py): the TETRAS and FTM
upper-limb items, item by item, before and after; totals over the items rated; a form entered
again supersedes the earlier one and both are kept; the change from before to after over the
items rated at both; every wrong item named in the 422."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, col, select

from db.models import AuditLog, ScaleRating
from server.app import Settings, create_app
from server.auth import issue_token
from server.scales import SCALES
from tests.support.service import CONSENT, local_client

ADMIN = "scales-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def a_session(c: TestClient) -> int:
    subj = c.post("/subjects", json={"code": "ET-SC-1", "consent": CONSENT}, headers=h()).json()
    return int(c.post("/sessions", json={"subject_id": subj["id"]}, headers=h()).json()["id"])


def test_the_definitions_are_the_upper_limb_items_of_each_scale(client: TestClient) -> None:
    viewer = issue_token(client.app.state.db, "vic", "viewer")  # type: ignore[attr-defined]
    defs = {d["scale"]: d for d in client.get("/scales", headers=h(viewer)).json()}
    tetras, ftm = defs["tetras_ul"], defs["ftm_ul"]
    assert [(i["number"], i["side"]) for i in tetras["items"]] == [
        *((n, side) for n in ("4a", "4b", "4c", "6") for side in ("right", "left")),
        ("7", "dominant"),
        ("8", "right"),
        ("8", "left"),
    ]
    assert tetras["scores"] == [0, 1, 1.5, 2, 2.5, 3, 3.5, 4] and tetras["max_total"] == 44
    assert [i["number"] for i in ftm["items"]] == ["5"] * 3 + ["6"] * 3 + ["10"] + [
        "11",
        "11",
        "12",
        "12",
        "13",
        "13",
        "14",
        "14",
    ]
    assert ftm["scores"] == [0, 1, 2, 3, 4] and ftm["max_total"] == 60
    assert tetras["timepoints"] == ["before", "after"]
    assert len({i["key"] for d in defs.values() for i in d["items"]}) == 11 + 15 - 1  # handwriting is in both


def test_before_and_after_totals_and_the_change_over_the_items_rated_at_both(client: TestClient) -> None:
    c = client
    ses = a_session(c)
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    every = {i.key: 3.0 for i in SCALES["tetras_ul"].items}
    before = {**every, "postural_forward_right": 3.5, "spiral_left": 2.5}
    r = c.post(f"/sessions/{ses}/scales", json={"scale": "tetras_ul", "timepoint": "before", "scores": before}, headers=h(op))
    assert r.status_code == 201, r.text
    got = r.json()
    assert got["total"] == 3.0 * 9 + 3.5 + 2.5 and got["rated"] == got["items"] == 11 and got["complete"]
    assert got["rated_by"] == "olga" and list(got["scores"]) == [i.key for i in SCALES["tetras_ul"].items]
    # after: the subject could not write (left out, not a 0); less tremor elsewhere
    after = {k: 2.0 for k in every if k != "handwriting"}
    r = c.post(f"/sessions/{ses}/scales", json={"scale": "tetras_ul", "timepoint": "after", "scores": after}, headers=h(op))
    assert r.status_code == 201 and r.json()["total"] == 20.0 and r.json()["rated"] == 10 and not r.json()["complete"]
    ftm = {"scale": "ftm_ul", "timepoint": "before", "scores": {"postural_right": 3, "action_right": 2}}
    assert c.post(f"/sessions/{ses}/scales", json=ftm, headers=h(op)).status_code == 201

    doc = c.get(f"/sessions/{ses}/scales", headers=h(op)).json()
    assert [(x["scale"], x["timepoint"]) for x in doc["ratings"]] == [
        ("tetras_ul", "before"),
        ("tetras_ul", "after"),
        ("ftm_ul", "before"),
    ]
    # over the 10 items rated at both: before 3.0 * 8 + 3.5 + 2.5 = 30, after 20 (handwriting's 3 is not a gain)
    assert doc["changes"] == [{"scale": "tetras_ul", "items": 10, "before": 30.0, "after": 20.0, "change": -10.0}]
    assert doc["superseded"] == 0

    # entered again: it supersedes, the earlier form is kept; the audit log says what was entered
    corrected = {**after, "handwriting": 2.5}
    r = c.post(
        f"/sessions/{ses}/scales",
        json={"scale": "tetras_ul", "timepoint": "after", "scores": corrected, "notes": "wrote the sentence after all"},
        headers=h(op),
    )
    assert r.status_code == 201
    doc = c.get(f"/sessions/{ses}/scales", headers=h(op)).json()
    assert doc["superseded"] == 1 and doc["ratings"][1]["notes"] == "wrote the sentence after all"
    assert doc["changes"][0] == {"scale": "tetras_ul", "items": 11, "before": 33.0, "after": 22.5, "change": -10.5}
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        assert len(s.exec(select(ScaleRating).where(ScaleRating.session_id == ses)).all()) == 4
        details = [a.detail for a in s.exec(select(AuditLog).where(col(AuditLog.path) == f"/sessions/{ses}/scales")).all()]
    assert details[-1] == f"tetras_ul after entered for session {ses}: total 22.5 over 11 of 11 items"


def test_a_wrong_form_is_refused_with_each_item_named(client: TestClient) -> None:
    c = client
    ses = a_session(c)

    def post(body: dict[str, object], token: str = ADMIN) -> tuple[int, object]:
        r = c.post(f"/sessions/{ses}/scales", json=body, headers=h(token))
        return r.status_code, r.json()

    # TETRAS has no 0.5 and FTM whole points only; an item of the other scale is not one of this
    code, body = post({"scale": "tetras_ul", "timepoint": "before", "scores": {"kinetic_left": 0.5, "rest_right": 1}})
    assert code == 422
    assert [(e["loc"], e["msg"]) for e in body["detail"]] == [  # type: ignore[index]
        (["body", "scores", "kinetic_left"], "0.5 is not a tetras_ul score: one of 0, 1, 1.5, 2, 2.5, 3, 3.5, 4"),
        (["body", "scores", "rest_right"], "tetras_ul has no item 'rest_right' (GET /scales lists them)"),
    ]
    code, body = post({"scale": "ftm_ul", "timepoint": "after", "scores": {"pouring_left": 2.5}})
    assert code == 422 and body["detail"][0]["msg"] == "2.5 is not a ftm_ul score: one of 0, 1, 2, 3, 4"  # type: ignore[index]
    code, body = post({"scale": "ftm_ul", "timepoint": "after", "scores": {}})
    assert code == 422 and body["detail"][0]["loc"] == ["body", "scores"]  # type: ignore[index]
    # out of 0-4, an unknown scale or time point: the schema refuses them
    assert post({"scale": "ftm_ul", "timepoint": "after", "scores": {"pouring_left": 5}})[0] == 422
    assert post({"scale": "updrs", "timepoint": "after", "scores": {"x": 1}})[0] == 422
    assert post({"scale": "ftm_ul", "timepoint": "during", "scores": {"pouring_left": 1}})[0] == 422
    # a viewer may read, not enter; no such session is a 404
    viewer = issue_token(c.app.state.db, "vic", "viewer")  # type: ignore[attr-defined]
    assert post({"scale": "ftm_ul", "timepoint": "after", "scores": {"pouring_left": 1}}, viewer)[0] == 403
    assert c.get(f"/sessions/{ses}/scales", headers=h(viewer)).status_code == 200
    assert c.get("/sessions/999/scales", headers=h()).status_code == 404
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        assert not s.exec(select(ScaleRating)).all()
