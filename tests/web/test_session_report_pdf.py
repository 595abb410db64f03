"""The session report's PDF (issue #24), printed by Debian's Chromium and read back with
poppler-utils: one section to a page (pdftotext page by page: each starts with its title), the
metrics table's numbers as ``GET /runs/{id}/metrics`` gives them, every page rendered to PNG
(pdftoppm) and not blank. The runs are stored ones (tests/support/clinical.py): the PDF is
under test, not the engine."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import Settings, create_app
from server.session_report import fmt
from tests.support.clinical import clinical_session
from tests.support.service import local_client

# Chromium's process and poppler's: after `make debs` (the browser pass), on the wall clock
pytestmark = [pytest.mark.browser, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parents[2]
ADMIN = "report-pdf-admin-token"
SECTIONS = [
    "Session report",
    "Pre-session checklist",
    "Safety limits in force",
    "Protocol and runs",
    "Tremor metrics",
    "Spectra",
    "Time series",
    "Clinical scales",
    "Trips, E-STOPs and overrides",
    "Software and parameters",
]


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def pdftotext(pdf: Path, page: int | None = None) -> str:
    pages = [] if page is None else ["-f", str(page), "-l", str(page)]
    return subprocess.run(["pdftotext", "-layout", *pages, str(pdf), "-"], capture_output=True, text=True, check=True).stdout


def test_the_pdf_has_a_page_per_section_and_the_metrics_of_each_run(client: TestClient, tmp_path: Path) -> None:
    assert shutil.which("chromium") and shutil.which("pdftotext") and shutil.which("pdftoppm"), "make debs installs them"
    c = client
    x = clinical_session(c, ADMIN)
    hdr = {"Authorization": f"Bearer {ADMIN}"}
    r = c.get(f"/sessions/{x['session']}/report?format=pdf", headers=hdr)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf" and r.content.startswith(b"%PDF-")
    assert r.headers["content-disposition"] == f'attachment; filename="session-{x["session"]}-ET-REP-1.pdf"'
    pdf = tmp_path / "report.pdf"
    pdf.write_bytes(r.content)

    info = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True, check=True).stdout
    n_pages = int(next(line.split()[-1] for line in info.splitlines() if line.startswith("Pages:")))
    size = next(line for line in info.splitlines() if line.startswith("Page size:"))
    assert "(A4)" in size, size  # the page's CSS: @page { size: A4 }
    # every section starts a page of its own, in order (the time series may run over two)
    starts = []
    for page in range(1, n_pages + 1):
        first = next(line.strip() for line in pdftotext(pdf, page).splitlines() if line.strip())
        if first in SECTIONS:
            starts.append(first)
    assert starts == SECTIONS and n_pages >= len(SECTIONS)

    # the metrics table, read from the PDF's text, against GET /runs/{id}/metrics
    text = pdftotext(pdf)
    for rid in (x["off"], x["active"], x["blinded"]):
        m = c.get(f"/runs/{rid}/metrics", headers=hdr).json()
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"run {rid} "))
        cells = line.split()
        got = cells[3:]  # after "run", the id and the block
        want = [
            *(fmt(v, ".2f") for v in m["metrics"]["peak_hz"]),
            *(fmt(v, ".3f") for v in m["metrics"]["tremor_rms_deg"]),
            *(fmt(v, ".3e") for v in m["metrics"]["tremor_band_power_rad2"]),
            *(fmt(None if m["reduction_vs_off"] is None else 100 * m["reduction_vs_off"][k], ".1f") for k in ("wfe", "rud")),
            fmt(m["metrics"]["max_abs_u_nm"], ".3f"),
        ]
        assert got == want, (rid, line)
    assert "ET-REP-1" in text and "self-test port unplugged, checked by hand" in text
    assert "Change after − before: -2 (5.5 → 3.5, over the 2 items rated at both)" in text

    # every page rendered to PNG, none of them blank
    subprocess.run(["pdftoppm", "-png", "-r", "60", str(pdf), str(tmp_path / "page")], check=True)
    pngs = sorted(tmp_path.glob("page-*.png"))
    assert len(pngs) == n_pages
    from PIL import Image

    for png in pngs:
        px = np.asarray(Image.open(png).convert("L"))
        assert (px < 128).mean() > 0.002, png.name  # some ink on every page
    shots = ROOT / "results" / "screenshots"
    shots.mkdir(parents=True, exist_ok=True)
    metrics_page = 1 + next(i for i in range(n_pages) if pdftotext(pdf, i + 1).lstrip().startswith("Tremor metrics"))
    shutil.copy(tmp_path / pngs[metrics_page - 1].name, shots / "session_report_metrics.png")
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        subprocess.run(
            ["pdftoppm", "-png", "-r", "90", "-f", str(metrics_page), "-l", str(metrics_page), "-singlefile", str(pdf),
             str(ROOT / "docs" / "img" / "session_report_metrics")],
            check=True,
        )  # fmt: skip
