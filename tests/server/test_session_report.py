"""The session report (issue #24, server/session_report.py): what it gathers (``format=json``)
equals what the resources say — the metrics table is ``GET /runs/{id}/metrics`` —, blinding
holds in it, and the HTML has each section on a page of its own with the numbers as printed.
The runs here are stored as a finished run leaves them (rows of a known tremor), no engine.
The PDF, printed by Chromium, is tested in tests/web/test_session_report_pdf.py."""

from __future__ import annotations

import re
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, col, select

from db.models import AuditLog
from server.app import Settings, create_app
from server.auth import issue_token
from server.session_report import METRICS_HEAD, metrics_rows
from tests.support.clinical import clinical_session
from tests.support.service import CONSENT, local_client

ADMIN = "report-admin-token"
NUM = ' class="num"'


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_the_report_says_what_the_resources_say(client: TestClient) -> None:
    c = client
    x = clinical_session(c, ADMIN)
    ses = x["session"]
    data = c.get(f"/sessions/{ses}/report?format=json", headers=h()).json()
    assert data["subject"]["code"] == "ET-REP-1" and data["session"]["medication_state"] == "off"
    assert [k["form_version"] for k in data["consents"]] == [CONSENT["form_version"]]
    assert data["checklist"] == c.get(f"/sessions/{ses}/checklist", headers=h()).json()
    assert [o["reason"] for o in data["overrides"]] == ["self-test port unplugged, checked by hand"]
    scales = c.get(f"/sessions/{ses}/scales", headers=h()).json()
    assert data["scales"]["ratings"] == scales["ratings"] and data["scales"]["changes"] == scales["changes"]
    # the metrics of each run are GET /runs/{id}/metrics's (an admin sees the blinded block too)
    runs = {r["id"]: r for r in data["runs"]}
    for rid in (x["off"], x["active"], x["blinded"]):
        m = c.get(f"/runs/{rid}/metrics", headers=h()).json()
        assert runs[rid]["metrics"] == m["metrics"], rid
        assert runs[rid]["reduction_vs_off"] == m["reduction_vs_off"]
    assert runs[x["active"]]["off_run_id"] == x["off"]
    red = runs[x["active"]]["reduction_vs_off"]
    assert red["wfe"] == pytest.approx(1 - (0.5 / 2.0) ** 2, abs=2e-3)  # power ∝ amplitude²
    assert red["rud"] == pytest.approx(1 - (0.4 / 1.0) ** 2, abs=2e-3)
    assert runs[x["active"]]["metrics"]["peak_hz"] == pytest.approx([5.5, 6.5], abs=0.1)
    assert runs[x["blinded"]]["condition"] == "active" and not runs[x["blinded"]]["blinded"]
    # every trip, E-STOP and marker; the routine commands left out
    assert [(e["run_id"], e["cause"]) for e in data["events"]] == [(x["active"], "torque_limit"), (x["active"], "estop")]
    assert len({r["parameters_sha256"] for r in data["runs"]}) == 2  # off and iorac differ; both iorac runs are alike
    assert data["limits"] == [
        {"label": "the scenario's [safety]", "id": None, "sha256": data["limits"][0]["sha256"],
         "limits": {"torque_max_nm": 1.5}, "runs": [x["off"], x["active"], x["blinded"]]}
    ]  # fmt: skip
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        audit = s.exec(select(AuditLog).where(col(AuditLog.path) == f"/sessions/{ses}/report")).all()
    assert [a.detail for a in audit] == [f"report of session {ses} (json)"]


def test_a_blinded_block_stays_blinded_in_the_report(client: TestClient) -> None:
    c = client
    x = clinical_session(c, ADMIN)
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    data = c.get(f"/sessions/{x['session']}/report?format=json", headers=h(op)).json()
    runs = {r["id"]: r for r in data["runs"]}
    b = runs[x["blinded"]]
    assert (b["controller"], b["condition"], b["metrics"], b["reduction_vs_off"], b["blinded"]) == (
        "blinded", "blinded", None, None, True
    )  # fmt: skip
    assert data["protocols"][0]["blinded"] and data["protocols"][0]["blocks"][0]["condition"] == "blinded"
    assert b["parameters_sha256"] == "blinded"  # equal hashes would group the blocks by condition
    assert runs[x["active"]]["metrics"] is not None  # the others are not hidden
    page = c.get(f"/sessions/{x['session']}/report", headers=h(op)).text
    row = re.search(rf"<tr><td[^>]*>run {x['blinded']}</td>.*?</tr>", page)
    assert row is not None and "blinded" in row.group(0) and "iorac" not in row.group(0)
    assert page.count("<svg") == 2 and f"run {x['blinded']}:" not in page  # in no figure


def test_the_html_has_a_page_per_section_and_the_numbers_as_printed(client: TestClient) -> None:
    c = client
    x = clinical_session(c, ADMIN)
    r = c.get(f"/sessions/{x['session']}/report?format=html", headers=h())
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    titles = re.findall(r"<section><h[12]>([^<]+)</h[12]>", page)
    assert titles == ["Session report", "Pre-session checklist", "Safety limits in force", "Protocol and runs",
                      "Tremor metrics", "Spectra", "Time series", "Clinical scales", "Trips, E-STOPs and overrides",
                      "Software and parameters"]  # fmt: skip
    assert "section { break-before: page; }" in page and "<script" not in page and "http" not in page.split("</style>")[0]
    assert "&lt;b&gt;visit&lt;/b&gt; 1" in page and "<b>visit</b>" not in page  # escaped
    data = c.get(f"/sessions/{x['session']}/report?format=json", headers=h()).json()
    for row in metrics_rows(data["runs"]):
        cells = "".join(f"<td{NUM if i >= 2 else ''}>{v}</td>" for i, v in enumerate(row))
        assert f"<tr>{cells}</tr>" in page
    assert len(metrics_rows(data["runs"])[0]) == len(METRICS_HEAD)
    active = next(r for r in metrics_rows(data["runs"]) if r[0] == f"run {x['active']}")
    assert active[8:10] == ["93.8", "84.0"]  # 1 − (0.5/2)², 1 − (0.4/1)², in %
    assert "Change after − before: -2 (5.5 → 3.5, over the 2 items rated at both)" in page
    assert "1 trips, 1 E-STOPs, 1 checklist overrides." in page
    assert "incomplete, overridden by an admin" in page
    assert c.get("/sessions/999/report", headers=h()).status_code == 404
    assert c.get(f"/sessions/{x['session']}/report?format=docx", headers=h()).status_code == 422


def test_without_chromium_the_pdf_is_a_503_that_says_so(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    c = client
    x = clinical_session(c, ADMIN)
    monkeypatch.setenv("TAWE_CHROMIUM", "/nonexistent/chromium")
    r = c.get(f"/sessions/{x['session']}/report?format=pdf", headers=h())
    assert r.status_code == 503 and "Chromium could not print the report" in r.json()["detail"]
    monkeypatch.setenv("TAWE_CHROMIUM", "")
    monkeypatch.setenv("PATH", "/nonexistent")
    r = c.get(f"/sessions/{x['session']}/report?format=pdf", headers=h())
    assert r.status_code == 503 and "which is not installed here" in r.json()["detail"]


def test_a_runs_spectrum_is_the_one_its_metrics_judge(client: TestClient) -> None:
    c = client
    x = clinical_session(c, ADMIN)
    sp = c.get(f"/runs/{x['active']}/spectrum", headers=h()).json()
    f, psd = np.asarray(sp["f_hz"]), np.asarray(sp["psd_deg2_hz"])
    assert f.max() <= 20.0 and f[1] - f[0] == pytest.approx(0.25)  # 4 s Welch segments
    assert f[np.argmax(psd[0])] == pytest.approx(5.5) and f[np.argmax(psd[1])] == pytest.approx(6.5)
    # its 3-12 Hz integral is the metrics' band power (in deg²), to the estimators' difference
    m = c.get(f"/runs/{x['active']}/metrics", headers=h()).json()["metrics"]
    band = (f >= 3.0) & (f <= 12.0)
    for j in range(2):
        assert float(psd[j, band].sum() * 0.25) == pytest.approx(np.degrees(np.degrees(m["tremor_band_power_rad2"][j])), rel=0.05)
    assert sp["off_run_id"] == x["off"] and np.asarray(sp["off_psd_deg2_hz"]).shape == psd.shape
    off = np.asarray(sp["off_psd_deg2_hz"])
    assert off[0][np.argmax(psd[0])] > 10 * psd[0].max()  # (2 / 0.5)² = 16 × the power at the peak
    # the feedback advice reads the exo-off recording: WFE at 5.5 Hz, RUD at 6.5 Hz, so more than a
    # tenth of the RUD power lies above 6.5 Hz and the shaped loop would amplify it
    adv = sp["feedback_advice"]
    assert adv["off_run_id"] == x["off"] and adv["recommended"] == "wide_band"
    assert adv["high_fraction"]["wfe"] < 0.01 < 0.3 < adv["high_fraction"]["rud"]
    assert adv["peak_hz"]["wfe"] == pytest.approx(5.5, abs=0.1) and adv["controller"]["bmflc_band_hz"] == [3.0, 12.0]
    assert c.get(f"/runs/{x['off']}/spectrum", headers=h()).json()["feedback_advice"] == adv  # the off run's own
    op = issue_token(c.app.state.db, "olga", "operator")  # type: ignore[attr-defined]
    r = c.get(f"/runs/{x['blinded']}/spectrum", headers=h(op))
    assert r.status_code == 409 and "blinded protocol" in r.json()["detail"]
