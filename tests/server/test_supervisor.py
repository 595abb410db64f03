"""server.supervisor.RunSupervisor on a simulated clock: a headless worker running a fixed number
of cycles completes the run with every cycle stored and the live tremor-band power of its last
2 s; a ring that overruns its reader is never silent (fresh database each)."""

from __future__ import annotations

import functools
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from sqlmodel import Session, select

from db.engine import init_db, make_engine
from db.models import Event
from db.samples import iter_chunks
from server.supervisor import RunSupervisor
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
from tawe_engine.signals import band_power
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.bench_runtime import _new_run, _stored
from tawe_lab.sim import engine_for_scenario

SCENARIO: dict[str, Any] = tomllib.loads((Path(__file__).resolve().parents[2] / "examples" / "passive.toml").read_text())
SCENARIO["safety"] = {"heartbeat_timeout_s": 0.5}


def run_headless(
    db_url: str, config: WorkerConfig, scenario: dict[str, Any] = SCENARIO
) -> tuple[Any, int, dict[str, Any], RunSupervisor]:
    db = make_engine(db_url)
    init_db(db)
    run_id = _new_run(db, scenario)
    factory = lambda sc: EngineWorker(functools.partial(engine_for_scenario, sc), config)  # noqa: E731
    sup = RunSupervisor(db, factory)
    sup.create(run_id, scenario, {}, None)
    sup.command(run_id, "arm", by="test")
    sup.command(run_id, "start", by="test")
    end = time.monotonic() + 120
    while sup.is_live(run_id) and time.monotonic() < end:
        time.sleep(0.1)
    sup.shutdown()
    return db, run_id, _stored(db, run_id, TELEMETRY.slices["cycle"].start), sup


def test_a_run_of_n_simulated_cycles_stores_exactly_n_samples(db_url: str) -> None:
    db, run_id, back, sup = run_headless(db_url, WorkerConfig(mode="headless", max_cycles=3000, warm_up_cycles=50))
    run = back["run"]
    assert (run["state"], run["reason"]) == ("completed", "the engine ran its 3000 cycles")
    assert back["stored"] == run["sample_count"] == 3000 and back["gaps"] == 0
    assert run["timing"]["samples_dropped"] == 0 and run["timing"]["cycles"] == 3000
    # the live tremor-band power is that of the last 2 s stored, for y and the true angles
    with Session(db) as s:
        rows = np.vstack(list(iter_chunks(s, run_id)))[-500:]
    sl = TELEMETRY.slices
    last = np.hstack([rows[:, sl["rho_rad"]], rows[:, sl["sim_rho_true_rad"]]])
    live = sup.live_band_power(run_id)
    assert live is not None
    np.testing.assert_allclose(live, [band_power(last[:, j], 250.0) for j in range(4)], rtol=1e-12)
    assert np.all(live > 0)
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
    live = sup.live_band_power(run_id)
    assert live is not None
    np.testing.assert_allclose(live, [band_power(last[:, j], 125.0) for j in range(4)], rtol=1e-12)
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
