"""Batch studies on Dask (tawe_lab.study): a LocalCluster bound to 127.0.0.1, results equal to
the serial simulation of each case, durable records, resume, failures and a killed worker."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import run_simulation
from tawe_lab.study import TIMING_KEYS, dask_client, run_study, to_json
from tawe_lab.study_spec import Case, expand, spec_from_text

SPEC = """
[study]
name = "four"
base = "active_fixed"
duration_s = 3.0
[set]
"controller.exo_on_s" = 0.5
[axes]
"subject.hand_mass_kg" = [0.3, 0.5]
"run.seed" = [3, 4]
"""


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """One LocalCluster (2 process workers on 127.0.0.1) for the runs that do not test making one."""

    with dask_client(None, 2) as client:
        yield client.scheduler_info()["address"]


def _study(text: str) -> tuple[Any, list[Case]]:
    spec, base = spec_from_text(text, "test", Path("."))
    return spec, expand(spec, base)


def _deterministic(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def test_a_study_equals_the_serial_runs_is_stored_whole_and_resumes(tmp_path: Path, scheduler: str) -> None:
    spec, cases = _study(SPEC)
    assert len(cases) == 4
    res = run_study(spec, cases, tmp_path, workers=2)
    s = res.summary
    assert (s["n_cases"], s["n_run"], s["n_skipped"], s["n_ok"], s["n_failed"]) == (4, 4, 0, 4, 0)
    assert s["workers"] == 2 and s["scheduler"].startswith("local (tcp://127.0.0.1:")
    assert s["dashboard"] is None or "127.0.0.1" in s["dashboard"]
    workers = {r["worker"] for r in res.rows}
    assert all(w and w.split(":")[-1] != str(os.getpid()) for w in workers)  # ran in the workers, not here
    for case, row in zip(cases, res.rows, strict=True):
        serial = to_json(run_simulation(parse_scenario(case.scenario)).summary)
        stored = json.loads(row["summary_json"])
        assert _deterministic(stored) == _deterministic(serial), case.inputs  # every metric, exactly
        assert row["tremor_power_reduction.wfe"] == serial["tremor_power_reduction"]["wfe"]
        assert row["seed"] == case.inputs["run.seed"] and row["input.subject.hand_mass_kg"] == case.inputs["subject.hand_mass_kg"]
    table = pq.read_table(tmp_path / "four.parquet").to_pylist()
    assert [r["case_id"] for r in table] == [c.case_id for c in cases]
    assert [r["max_abs_u_exo_nm"] for r in table] == [r["max_abs_u_exo_nm"] for r in res.rows]
    assert {"input.run.seed", "software_version", "case_wall_time_s", "error", "scenario_json"} <= set(table[0])
    assert all(r["case_wall_time_s"] > r["wall_time_s"] for r in table)  # the case (with its baseline) and its exo-on run
    assert json.loads(table[2]["scenario_json"]) == cases[2].scenario
    # the same spec again: nothing runs (no cluster starts), the results are the stored ones
    again = run_study(spec, cases, tmp_path, workers=2)
    assert (again.summary["n_run"], again.summary["n_skipped"], again.summary["workers"]) == (0, 4, None)
    assert [r["summary_json"] for r in again.rows] == [r["summary_json"] for r in res.rows]
    # a record lost (a study stopped mid-way): only that case runs again
    (tmp_path / "four.cases" / f"{cases[1].case_id}.json").unlink()
    (tmp_path / "four.cases" / f"{cases[3].case_id}.json").write_text('{"case_id": "half-writ')  # torn write
    third = run_study(spec, cases, tmp_path, scheduler=scheduler)
    assert (third.summary["n_run"], third.summary["n_skipped"], third.summary["n_ok"]) == (2, 2, 4)
    assert [r["summary_json"] for r in third.rows][1] is not None


def test_a_failing_case_is_recorded_and_run_again_on_resume(tmp_path: Path, scheduler: str) -> None:
    # straps 30 cm off: a valid scenario whose linkage cannot close (ClosureError at run time);
    # the other case is unaffected
    spec, cases = _study(
        SPEC.replace(
            '"subject.hand_mass_kg" = [0.3, 0.5]\n"run.seed" = [3, 4]', '"subject.d_a1_m" = [[0.0, 0.0, 0.0], [0.3, 0.3, 0.3]]'
        )
    )
    res = run_study(spec, cases, tmp_path, scheduler=scheduler)
    assert (res.summary["n_ok"], res.summary["n_failed"]) == (1, 1)
    bad = res.summary["failed"][0]
    assert bad["case_index"] == 1 and bad["error"].startswith("ClosureError: the exoskeleton cannot close the chain")
    assert res.rows[1]["summary_json"] is None and res.rows[0]["error"] is None
    assert pq.read_table(tmp_path / "four.parquet").column("error").to_pylist() == [None, bad["error"]]
    again = run_study(spec, cases, tmp_path, scheduler=scheduler)
    assert (again.summary["n_run"], again.summary["n_skipped"], again.summary["n_failed"]) == (1, 1, 1)


def test_a_worker_killed_mid_case_is_retried_and_the_study_ends(tmp_path: Path) -> None:
    """The study on an existing scheduler (``scheduler=``, as ``--scheduler``); one worker killed
    while it runs a case. The busy worker is read from the in-process scheduler, not through a
    second client: two clients made at once in one process under load once left the study's
    client waiting forever (its tasks computed, never delivered)."""
    from distributed import LocalCluster

    spec, cases = _study(SPEC.replace("duration_s = 3.0", "duration_s = 6.0"))
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0"
    ) as cluster:
        out: dict[str, Any] = {}

        def study() -> None:
            out["res"] = run_study(spec, cases, tmp_path, scheduler=cluster.scheduler_address)

        th = threading.Thread(target=study)
        th.start()
        deadline = time.monotonic() + 120
        pid = None
        while pid is None and time.monotonic() < deadline and th.is_alive():
            busy = [ws for ws in list(cluster.scheduler.workers.values()) if ws.processing]
            if busy and (tmp_path / "four.cases").exists():
                time.sleep(0.5)  # inside the case's simulation
                pid = busy[0].pid
            time.sleep(0.05)
        assert pid is not None, "no case was running"
        os.kill(pid, signal.SIGKILL)
        th.join(300)
        assert not th.is_alive()
    s = out["res"].summary
    assert s["n_cases"] == 4 and s["n_ok"] + s["n_failed"] == 4
    assert all(r["error"] is None or "KilledWorker" in r["error"] for r in out["res"].rows)
    assert s["n_ok"] == 4  # the scheduler ran the killed worker's case again
    assert str(pid) not in {r["worker"].split(":")[-1] for r in out["res"].rows}
