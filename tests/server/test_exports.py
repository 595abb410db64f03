"""Exports and sample reads of a long run, streamed chunk by chunk (issue #21): every sample,
in order, across several Parquet row groups and many chunks, equal to what was stored."""

from __future__ import annotations

import io
from collections.abc import Iterator

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from db.records import new_run_row
from db.samples import ChunkWriter
from server.app import Settings, create_app
from server.mat_export import mat_name
from server.streaming import EXPORT_ROW_GROUP
from tawe_engine.telemetry import TELEMETRY
from tests.support.service import local_client

ADMIN = "export-admin-token"
N = 2 * EXPORT_ROW_GROUP + 1234  # three row groups, 90 chunks


@pytest.fixture
def stored(db_url: str) -> Iterator[tuple[TestClient, int, np.ndarray]]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        db = c.app.state.db  # type: ignore[attr-defined]
        rid = new_run_row(db, {})
        rows = np.random.default_rng(3).normal(size=(N, TELEMETRY.width))
        cyc = TELEMETRY.slices["cycle"].start
        rows[:, cyc] = np.arange(N)
        rows[5, 7] = np.nan  # a missing value stays missing
        w = ChunkWriter(db, rid, cycle_col=cyc)
        for k in range(0, N, 250):
            w.add(rows[k : k + 250])
            w.flush()
        yield c, rid, rows


def h() -> dict[str, str]:
    return {"Authorization": f"Bearer {ADMIN}"}


def test_parquet_and_csv_hold_every_sample_in_order(stored: tuple[TestClient, int, np.ndarray]) -> None:
    c, rid, rows = stored
    pq_resp = c.get(f"/runs/{rid}/export?format=parquet", headers=h())
    f = pq.ParquetFile(io.BytesIO(pq_resp.content))
    assert f.metadata.num_row_groups == 3 and f.metadata.num_rows == N
    back = np.column_stack([f.read().column(n).to_numpy() for n in TELEMETRY.column_names()])
    np.testing.assert_array_equal(back, rows)  # bit for bit, NaN where it was
    csv = np.loadtxt(io.StringIO(c.get(f"/runs/{rid}/export?format=csv", headers=h()).text), delimiter=",", skiprows=1)
    np.testing.assert_allclose(csv, rows, rtol=1e-8)  # %.9g


def test_sample_reads_page_across_chunks(stored: tuple[TestClient, int, np.ndarray]) -> None:
    c, rid, rows = stored
    for start, stop, every in ((0, None, 1), (249, 1251, 7), (N - 3, None, 1), (10_000, 10_001, 1), (N, None, 1)):
        doc = c.get(
            f"/runs/{rid}/samples", params={"start": start, **({"stop": stop} if stop else {}), "every": every}, headers=h()
        ).json()
        want = rows[start : (stop or N) : every]
        got = np.array([[np.nan if v is None else v for v in r] for r in doc["rows"]]).reshape(-1, TELEMETRY.width)
        np.testing.assert_array_equal(got, want)


def test_the_matlab_file_holds_every_channel_with_units_and_the_run(stored: tuple[TestClient, int, np.ndarray]) -> None:
    import scipy.io

    c, rid, rows = stored
    r = c.get(f"/runs/{rid}/export?format=mat", headers=h())
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-matlab-data"
    assert r.headers["content-disposition"] == f'attachment; filename="run-{rid}.mat"'
    m = scipy.io.loadmat(io.BytesIO(r.content), squeeze_me=False)
    for ch in TELEMETRY.channels:
        got = m[mat_name(ch.name)]
        assert got.shape == (N, ch.width), ch.name
        np.testing.assert_array_equal(got, rows[:, TELEMETRY.slices[ch.name]])  # bit for bit, NaN kept
        assert m["units"][mat_name(ch.name)][0, 0][0] == ch.unit
    run = m["run"]
    assert int(run["id"][0, 0][0, 0]) == rid and int(run["sample_count"][0, 0][0, 0]) == N
    assert run["scenario_json"][0, 0][0] == "{}"
    assert mat_name("rho_rad") == "rho_rad" and mat_name("2x-y") == "x2x_y" and len(mat_name("a" * 80)) == 63
