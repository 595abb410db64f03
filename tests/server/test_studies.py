"""``/studies`` (server.studies): an operator starts a batch study, watches it, reads its
results; refusals; one at a time; cancel, resume, and a service restart that interrupts it."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import Settings, create_app
from server.auth import issue_token
from tests.support.service import local_client

ADMIN = "studies-admin-token"
SPEC = """
[study]
name = "svc"
base = "active_fixed"
duration_s = {duration}
[set]
"controller.exo_on_s" = 1.0
[axes]
"subject.hand_mass_kg" = [0.3, 0.5]
"""


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def settings(db_url: str, tmp_path: Path) -> Settings:
    return Settings(db_url=db_url, admin_token=ADMIN, studies_dir=str(tmp_path / "studies"))


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with local_client(create_app(settings)) as c:
        yield c


def ended(c: TestClient, sid: int, timeout_s: float = 180.0) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    while (r := c.get(f"/studies/{sid}", headers=h()).json())["state"] == "running":
        assert time.monotonic() < end, r
        time.sleep(0.2)
    return dict(r)


def test_an_operator_runs_cancels_resumes_and_reads_a_study(client: TestClient) -> None:
    c = client
    r = c.post("/studies", json={"spec": SPEC.format(duration=8.0), "workers": 1}, headers=h())
    assert r.status_code == 201, r.text
    st = r.json()
    sid = st["id"]
    assert (st["name"], st["state"], st["n_cases"], st["workers"]) == ("svc", "running", 2, 1)
    again = c.post("/studies", json={"spec": SPEC.format(duration=8.0)}, headers=h())
    assert again.status_code == 409 and "one study at a time" in again.json()["detail"]
    end = time.monotonic() + 120
    while c.get(f"/studies/{sid}", headers=h()).json()["n_recorded"] < 1:  # the first case is stored
        assert time.monotonic() < end
        time.sleep(0.2)
    if (r := c.post(f"/studies/{sid}/cancel", headers=h())).status_code == 409:
        # a loaded machine held this test back until the study had ended by itself
        assert "not running" in r.json()["detail"] and ended(c, sid)["state"] == "completed"
        done = ended(c, sid)
    else:
        assert r.status_code == 200
        st = ended(c, sid)  # (the second case may have been stored before the cancel took)
        assert st["state"] == "cancelled" and st["n_recorded"] in (1, 2) and "resume" in st["reason"]
        assert c.post(f"/studies/{sid}/cancel", headers=h()).status_code == 409
        assert c.post(f"/studies/{sid}/resume", headers=h()).json()["state"] == "running"
        done = ended(c, sid)  # the resumed study runs only the cases not yet recorded
        assert done["summary"]["n_skipped"] == st["n_recorded"]
    assert done["state"] == "completed", done
    assert done["n_recorded"] == 2 and done["summary"]["n_ok"] == 2
    assert Path(done["summary"]["parquet"]).is_file() and Path(done["summary"]["plot"]).is_file()
    rows = c.get(f"/studies/{sid}/results", headers=h()).json()
    assert [r["inputs"] for r in rows] == [{"subject.hand_mass_kg": 0.3}, {"subject.hand_mass_kg": 0.5}]
    assert all(r["error"] is None and 0.0 < r["tremor_power_reduction"]["wfe"] < 1.0 for r in rows)
    assert [s["id"] for s in c.get("/studies", headers=h()).json()] == [sid]
    assert c.post(f"/studies/{sid}/resume", headers=h()).status_code == 409  # completed: nothing to resume
    assert c.post("/studies/999/resume", headers=h()).status_code == 404


def test_a_study_left_running_by_a_stopped_service_is_interrupted_and_resumable(settings: Settings) -> None:
    from sqlmodel import Session

    from db.engine import init_db, make_engine
    from db.models import Study

    db = make_engine(settings.db_url)  # what a service killed mid-study leaves: a row still running
    init_db(db)
    with Session(db) as s:
        s.add(Study(name="svc", spec=SPEC.format(duration=8.0), n_cases=2, created_by="test"))
        s.commit()
    db.dispose()
    with local_client(create_app(settings)) as c:
        (st,) = c.get("/studies", headers=h()).json()
        assert st["state"] == "interrupted" and "service stopped" in st["reason"]
        assert c.post(f"/studies/{st['id']}/resume", headers=h()).json()["state"] == "running"
    # and the service stopping under a running study: its process ends, the row says interrupted
    with local_client(create_app(settings)) as c:
        (again,) = c.get("/studies", headers=h()).json()
        assert again["state"] == "interrupted" and "service stopped" in again["reason"]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (SPEC.format(duration=4.0).replace('base = "active_fixed"', 'base = "/etc/passwd"'), "shipped example"),
        (SPEC.format(duration=4.0).replace("hand_mass_kg", "hand_mas_kg"), "unknown key"),
        (SPEC.format(duration=4.0).replace("[0.3, 0.5]", "[0.3, -1.0]"), "case 1"),
        ("[study\nname=", "not valid TOML"),
    ],
)
def test_a_bad_spec_is_a_422_naming_the_problem(client: TestClient, spec: str, message: str) -> None:
    r = client.post("/studies", json={"spec": spec}, headers=h())
    assert r.status_code == 422, r.text
    assert message in r.text
    assert client.get("/studies", headers=h()).json() == []


def test_viewers_cannot_start_or_list_studies(client: TestClient) -> None:
    viewer = issue_token(client.app.state.db, "vera", "viewer")  # type: ignore[attr-defined]
    assert client.post("/studies", json={"spec": SPEC.format(duration=4.0)}, headers=h(viewer)).status_code == 403
    assert client.get("/studies", headers=h(viewer)).status_code == 403
