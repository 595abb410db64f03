"""Benchmarks of the engine as a whole: ``tawe bench loop`` (headless, lock-step) and
``tawe bench rt`` (wall clock in the worker process, with and without a second process loading
the IPC and telemetry path). Keys in docs/cli.md, results in docs/benchmarks.md."""

from __future__ import annotations

import functools
import math
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from tawe_lab.machine import machine_info, pin_one_core

__all__ = ["bench_loop", "bench_rt"]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "examples" / "active_fixed.toml"


def _scenario(duration_s: float, **estimation: Any) -> Any:
    from tawe_lab.scenario import load_scenario

    sc = load_scenario(SCENARIO, duration_s=duration_s)
    if estimation:
        sc = sc.model_copy(update={"estimation": sc.estimation.model_copy(update=estimation)})
    return sc


def bench_loop(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Headless full pipeline — tilt fusion, WKI (full model, SP-EKF), SVR-VME on both DOFs,
    IO-RAC with the BMFLC term, safety — against the constrained plant at 1 kHz, lock-step on
    one core; for the WKI parameter update every cycle and every 4th cycle (DESIGN.md §8)."""
    from tawe_engine.runtime.engine import run_headless
    from tawe_lab.sim import build_engine, build_simulation, schedule_for

    core = pin_one_core()
    seconds = 10.0 if quick else 30.0
    prog = progress or (lambda d, t: None)
    warm = build_engine(build_simulation(_scenario(7.5)))
    run_headless(warm, 250)  # load the compiled kernels outside the timed runs
    configs: dict[str, Any] = {}
    for j, (name, div) in enumerate((("wki_every_cycle", 1), ("wki_every_4th_cycle", 4))):
        sc = _scenario(seconds, wki_divisor=div)
        eng = build_engine(build_simulation(sc))
        n = round(seconds * sc.run.control_rate_hz)

        def p(done: float, tot: float, j: int = j) -> None:
            prog(j * seconds + done, 2 * seconds)

        res = run_headless(eng, n, schedule=schedule_for(sc), progress=p)
        ch = res.channels()
        on = ch["t_s"] >= sc.controller.exo_on_s + 2.0
        comp = ch["compute_s"][on] * 1e6
        err = ch["rho_rad"][on] - ch["sim_rho_true_rad"][on]
        configs[name] = {
            "wki_divisor": div,
            "realtime_factor": (n / sc.run.control_rate_hz) / res.wall_s,
            "cycle_us_p50": float(np.percentile(comp, 50)),
            "cycle_us_p99": float(np.percentile(comp, 99)),
            "cycle_us_max": float(np.max(comp)),
            "us_per_cycle_with_plant": res.wall_s / n * 1e6,
            "wki_rho_error_rms_rad": [float(v) for v in np.sqrt(np.mean(err**2, axis=0))],
            "voluntary_tracking_rms_rad": [
                float(v) for v in np.sqrt(np.mean((ch["sim_rho_true_rad"][on] - ch["sim_rho_intended_rad"][on]) ** 2, axis=0))
            ],
            "trips": sum(e["kind"] == "trip" for e in res.events),
        }
    main = configs["wki_every_cycle"]
    return {
        "bench": "loop",
        "what": "headless full pipeline (WKI, 2x SVR-VME, IO-RAC + BMFLC, safety) + constrained plant 1 kHz",
        "scenario": str(SCENARIO.relative_to(ROOT)),
        "sim_seconds_per_config": seconds,
        "realtime_factor": main["realtime_factor"],
        "cycle_us_p50": main["cycle_us_p50"],
        "cycle_us_p99": main["cycle_us_p99"],
        "configs": configs,
        "cycle_measures": "sensor read -> pipeline -> servo write (the plant's 4 RK4 steps are outside)",
        "goal_realtime_factor": 10.0,
        "goal_cycle_us_p99": 1000.0,
        "pinned_core": core,
        "machine": machine_info(),
    }


def _load_process(ring_name: str, width: int, stop: Any, out: Any) -> None:
    """Stands in for the server: drains the telemetry ring continuously, decimates to 60 Hz for
    five 'clients' and JSON-encodes the frames, as a busy service would."""
    import json

    from tawe_engine.runtime.ring import TelemetryRing

    ring = TelemetryRing(width, name=ring_name)
    rd = ring.reader()
    frames = 0
    t_next = time.perf_counter()
    while not stop.is_set():
        rows, _ = rd.read()
        frames += rows.shape[0]
        now = time.perf_counter()
        if now >= t_next and rows.shape[0]:
            t_next = now + 1 / 60
            for _ in range(5):
                json.dumps({"rows": rows[-1].tolist()})
        x = 0.0
        for i in range(20000):  # a slice of busy work between reads
            x += math.sqrt(i)
        time.sleep(0.001)
    out.put({"frames": frames, "dropped": rd.dropped})
    ring.close()


def _one_rt(seconds: float, loaded: bool, prog: Any, offset: float, total: float) -> dict[str, Any]:
    from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
    from tawe_engine.telemetry import TELEMETRY
    from tawe_lab.sim import engine_for_scenario

    sc = _scenario(max(seconds + 10.0, 60.0))
    cpus = sorted(__import__("os").sched_getaffinity(0))
    cfg = WorkerConfig(cpu=cpus[-1], stats_window=int(seconds * 250) + 500)
    w = EngineWorker(functools.partial(engine_for_scenario, sc.model_dump()), cfg)
    w.start()
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    q: Any = ctx.Queue()
    load = None
    try:
        time.sleep(0.5)
        w.wait_until_healthy()
        w.command("arm")
        w.command("start")
        time.sleep(0.5)  # past the ramp-in; measure a clean window from here
        if loaded:
            assert w.ring is not None
            load = ctx.Process(target=_load_process, args=(w.ring.name, TELEMETRY.width, stop, q), daemon=True)
            load.start()
        base = w.stats()
        t0 = time.monotonic()
        markers = 0
        while time.monotonic() - t0 < seconds:
            if loaded:
                w.marker(f"m{markers}")  # the command path busy too
                markers += 1
            time.sleep(0.05)
            prog(offset + time.monotonic() - t0, total)
        st = w.stats()
    finally:
        stop.set()
        load_out = q.get(timeout=10) if load is not None else None
        if load is not None:
            load.join(5)
        final = w.stop()
    cycles = st["cycles"] - base["cycles"]
    misses = st["deadline_misses"] - base["deadline_misses"]
    events = w.events()
    return {
        "loaded": loaded,
        "seconds": seconds,
        "cycles": cycles,
        "deadline_misses": misses,
        "deadline_miss_fraction": misses / cycles if cycles else None,
        "start_jitter_us_p50": st.get("start_jitter_us_p50"),
        "start_jitter_us_p99": st.get("start_jitter_us_p99"),
        "start_jitter_us_max": st.get("start_jitter_us_max"),
        "compute_us_p50": st.get("compute_us_p50"),
        "compute_us_p99": st.get("compute_us_p99"),
        "compute_us_max": st.get("compute_us_max"),
        "period_us_p99": st.get("period_us_p99"),
        "trips": [e for e in events if e["kind"] == "trip"],
        "markers_sent": markers,
        "load_process": load_out,
        "worker_cpu": cfg.cpu,
        "final_cycles": final.get("cycles"),
    }


def bench_rt(*, quick: bool = False, progress: Any = None, seconds: float | None = None) -> dict[str, Any]:
    """Wall-clock 250 Hz loop in the spawned worker (asyncio, absolute deadlines, spin before
    each deadline, BLAS limited to one thread), full pipeline armed and running against the sim
    plant; once alone and once with a second process reading the telemetry ring and a stream of
    commands. Percentiles are over the measured window (the first second after start is left out)."""
    s = float(seconds if seconds is not None else (3.0 if quick else 20.0))
    prog = progress or (lambda d, t: None)
    runs = [_one_rt(s, False, prog, 0.0, 2 * s), _one_rt(s, True, prog, s, 2 * s)]
    worst = max(runs, key=lambda r: r["deadline_miss_fraction"] or 0.0)
    return {
        "bench": "rt",
        "what": "wall-clock worker loop, full pipeline running on the sim plant, without and with IPC/telemetry load",
        "scenario": str(SCENARIO.relative_to(ROOT)),
        "deadline_miss_fraction": max(r["deadline_miss_fraction"] or 0.0 for r in runs),
        "start_jitter_us_p99": max(r["start_jitter_us_p99"] or 0.0 for r in runs),
        "worst_run": "loaded" if worst["loaded"] else "unloaded",
        "runs": {"unloaded": runs[0], "loaded": runs[1]},
        "goal_deadline_miss_fraction": 0.001,
        "goal_start_jitter_us_p99": 500.0,
        "machine": machine_info(),
    }
