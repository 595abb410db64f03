"""server.supervisor.RunSupervisor on a simulated clock: a headless worker running a fixed number
of cycles completes the run with every cycle stored and the live tremor-band power of its last
2 s; a ring that overruns its reader is never silent (fresh database each)."""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np
import pytest
from sqlmodel import Session, select

from db.engine import init_db, make_engine
from db.models import Event, Run
from db.records import new_run_row, stored_summary
from db.samples import iter_chunks
from server.supervisor import RunSupervisor
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
from tawe_engine.signals import band_power, peak_frequency
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.example_scenarios import load_example
from tawe_lab.sim import engine_for_scenario

pytestmark = pytest.mark.realtime  # the service runs real engine workers on the wall clock

SCENARIO: dict[str, Any] = load_example("passive")
SCENARIO["safety"] = {"heartbeat_timeout_s": 0.5}


def _run_until_not_live(sup: RunSupervisor, run_id: int, scenario: dict[str, Any], *, timeout_s: float, poll_s: float) -> None:
    """Create, arm and start the run, then poll until it is no longer live (or the timeout)."""
    sup.create(run_id, scenario, {}, None)
    sup.command(run_id, "arm", by="test")
    sup.command(run_id, "start", by="test")
    end = time.monotonic() + timeout_s
    while sup.is_live(run_id) and time.monotonic() < end:
        time.sleep(poll_s)


def run_headless(
    db_url: str, config: WorkerConfig, scenario: dict[str, Any] = SCENARIO
) -> tuple[Any, int, dict[str, Any], RunSupervisor]:
    db = make_engine(db_url)
    init_db(db)
    run_id = new_run_row(db, scenario)
    factory = lambda sc: EngineWorker(functools.partial(engine_for_scenario, sc), config)  # noqa: E731
    sup = RunSupervisor(db, factory)
    _run_until_not_live(sup, run_id, scenario, timeout_s=120.0, poll_s=0.1)
    assert sup.wait_settled(run_id, 30.0)
    sup.shutdown()
    return db, run_id, stored_summary(db, run_id, TELEMETRY.slices["cycle"].start), sup


def test_a_run_of_n_simulated_cycles_stores_exactly_n_samples(db_url: str) -> None:
    db, run_id, back, sup = run_headless(db_url, WorkerConfig(mode="headless", max_cycles=3000, warm_up_cycles=50))
    run = back["run"]
    assert (run["state"], run["reason"]) == ("completed", "the engine ran its 3000 cycles")
    assert back["stored"] == run["sample_count"] == 3000 and back["gaps"] == 0
    assert run["timing"]["samples_dropped"] == 0 and run["timing"]["cycles"] == 3000
    # the live tremor-band power and peak frequency are those of the last 2 s stored, for y and
    # the true angles
    with Session(db) as s:
        rows = np.vstack(list(iter_chunks(s, run_id)))[-500:]
    sl = TELEMETRY.slices
    last = np.hstack([rows[:, sl["rho_rad"]], rows[:, sl["sim_rho_true_rad"]]])
    live = sup.live_tremor(run_id)
    assert live is not None
    np.testing.assert_allclose(live[:4], [band_power(last[:, j], 250.0) for j in range(4)], rtol=1e-12)
    np.testing.assert_array_equal(live[4:], [peak_frequency(last[:, j], 250.0) for j in range(4)])
    assert np.all(live[:4] > 0) and np.all((live[4:] >= 3.0) & (live[4:] <= 12.0))
    db.dispose()


def test_the_live_band_power_follows_the_control_rate(db_url: str) -> None:
    """At 125 Hz the live window is 250 cycles and the band power is taken at 125 Hz."""
    sc = {**SCENARIO, "run": {**SCENARIO["run"], "control_rate_hz": 125.0}}
    db, run_id, back, sup = run_headless(db_url, WorkerConfig(mode="headless", max_cycles=1000, warm_up_cycles=50), sc)
    assert back["run"]["state"] == "completed" and back["stored"] == 1000
    with Session(db) as s:
        rows = np.vstack(list(iter_chunks(s, run_id)))
    sl = TELEMETRY.slices
    assert np.allclose(np.diff(rows[:, sl["t_s"]].ravel()), 1.0 / 125.0)
    last = np.hstack([rows[:, sl["rho_rad"]], rows[:, sl["sim_rho_true_rad"]]])[-250:]
    live = sup.live_tremor(run_id)
    assert live is not None
    np.testing.assert_allclose(live[:4], [band_power(last[:, j], 125.0) for j in range(4)], rtol=1e-12)
    db.dispose()


def test_a_ring_overrun_is_recorded_not_silent(db_url: str) -> None:
    # a 20-row ring against a writer that drains every 0.2 s: the engine laps the reader
    db, run_id, back, _ = run_headless(
        db_url, WorkerConfig(mode="headless", max_cycles=3000, warm_up_cycles=50, ring_capacity=20)
    )
    run = back["run"]
    assert run["state"] == "completed", run["reason"]
    dropped = run["timing"]["samples_dropped"]
    assert dropped > 0
    assert back["stored"] + dropped == 3000  # what is stored and what is reported lost add up
    assert back["gaps"] > 0  # and the stored cycles show where
    with Session(db) as s:
        ev = s.exec(select(Event).where(Event.run_id == run_id, Event.kind == "data")).all()
        assert sum(int(e.values["rows"]) for e in ev) == dropped and {e.cause for e in ev} == {"samples dropped"}
    db.dispose()


def _ending_slowly(db_url: str) -> tuple[Any, RunSupervisor, int, list[str]]:
    """A 500-cycle run whose final write is slowed by 1 s, returned as soon as it is no longer
    live: final in memory, its end not yet stored. The log records worker starts and that write."""
    db = make_engine(db_url)
    init_db(db)
    run_id = new_run_row(db, SCENARIO)
    log: list[str] = []

    def factory(sc: dict[str, Any]) -> EngineWorker:
        log.append("worker")
        return EngineWorker(
            functools.partial(engine_for_scenario, sc), WorkerConfig(mode="headless", max_cycles=500, warm_up_cycles=20)
        )

    sup = RunSupervisor(db, factory)
    write = sup._update_run

    def slow_write(rid: int, **fields: Any) -> None:
        if fields.get("ended_at") is not None:
            time.sleep(1.0)
        write(rid, **fields)
        if fields.get("ended_at") is not None:
            log.append(f"stored {rid}")

    sup._update_run = slow_write  # type: ignore[method-assign]
    _run_until_not_live(sup, run_id, SCENARIO, timeout_s=60.0, poll_s=0.01)
    assert not sup.is_live(run_id)
    assert not sup.wait_settled(run_id, 0.0)
    return db, sup, run_id, log


def test_shutdown_returns_once_the_ending_run_isstored_summary(db_url: str) -> None:
    """The run turns final before its last rows, the worker's stop and its state are written
    (CI once read 'running' here): shutdown() waits for that write."""
    db, sup, run_id, _ = _ending_slowly(db_url)
    sup.shutdown()
    back = stored_summary(db, run_id, TELEMETRY.slices["cycle"].start)
    assert back["run"]["state"] == "completed" and back["stored"] == 500
    assert sup.wait_settled(run_id, 0.0)
    db.dispose()


def test_a_new_run_waits_for_the_ending_one(db_url: str) -> None:
    """No second worker while the first is still being stopped and stored."""
    db, sup, run_id, log = _ending_slowly(db_url)
    with Session(db) as s:
        first = s.get(Run, run_id)
        assert first is not None
        row = Run(session_id=first.session_id, scenario=SCENARIO)
        s.add(row)
        s.commit()
        second = row.id or 0
    sup.create(second, SCENARIO, {}, None)
    assert log == ["worker", f"stored {run_id}", "worker"]  # the second worker only after the first run is stored
    assert stored_summary(db, run_id, TELEMETRY.slices["cycle"].start)["run"]["state"] == "completed"
    assert sup.is_live(second)
    sup.shutdown()
    db.dispose()
