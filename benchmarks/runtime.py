"""Benchmarks of the engine as a whole: ``tawe bench loop`` (headless, lock-step) and
``tawe bench rt`` (wall clock in the worker process, with and without a second process loading
the IPC and telemetry path). Keys in docs/cli.md, results in docs/benchmarks.md."""

from __future__ import annotations

import functools
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from db.engine import init_db, make_engine
from db.records import new_run_row, stored_summary
from db.samples import ChunkWriter
from server.client import LabClient
from server.process import service_process, started_service
from server.supervisor import RunSupervisor
from tawe_engine.runtime.engine import run_headless
from tawe_engine.runtime.processes import process_context
from tawe_engine.runtime.ring import TelemetryRing
from tawe_engine.runtime.scheduling import DEFAULT_RT_PRIORITY, apply_scheduling
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig, timing_summary
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.example_scenarios import load_example
from tawe_lab.machine import cpu_burners, machine_info, pin_one_core
from tawe_lab.scenario import example_scenario
from tawe_lab.sim import build_engine, build_simulation, engine_for_scenario, schedule_for

__all__ = ["bench_export", "bench_loop", "bench_persist", "bench_rt", "bench_service"]

SCENARIO = "examples/active_fixed.toml"  # what the JSON says the runs ran


def _scenario(duration_s: float, **estimation: Any) -> Any:
    sc = example_scenario("active_fixed", duration_s=duration_s)
    if estimation:
        sc = sc.model_copy(update={"estimation": sc.estimation.model_copy(update=estimation)})
    return sc


def bench_loop(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Headless full pipeline — tilt fusion, WKI (full model, SP-EKF), SVR-VME on both DOFs,
    IO-RAC with the BMFLC term, safety — against the constrained plant at 1 kHz, lock-step on
    one core; for the WKI parameter update every cycle and every 4th cycle (DESIGN.md §8)."""

    core = pin_one_core()
    seconds = 10.0 if quick else 30.0
    prog = progress or (lambda d, t: None)
    warm = build_engine(build_simulation(_scenario(7.5)))
    run_headless(warm, 250)  # load the compiled kernels outside the timed runs
    configs: dict[str, Any] = {}
    repeats = 1 if quick else 3
    total = 2 * repeats * seconds
    done = 0.0
    for name, div in (("wki_every_cycle", 1), ("wki_every_4th_cycle", 4)):
        runs = []
        for _ in range(repeats):
            sc = _scenario(seconds, wki_divisor=div)
            eng = build_engine(build_simulation(sc))
            n = round(seconds * sc.run.control_rate_hz)

            def p(d: float, tot: float, base: float = done) -> None:
                prog(base + d, total)

            res = run_headless(eng, n, schedule=schedule_for(sc), progress=p)
            done += seconds
            ch = res.channels()
            on = ch["t_s"] >= sc.controller.exo_on_s + 2.0
            comp = ch["compute_s"][on] * 1e6
            err = ch["rho_rad"][on] - ch["sim_rho_true_rad"][on]
            runs.append(
                {
                    "realtime_factor": (n / sc.run.control_rate_hz) / res.wall_s,
                    "cycle_us_p50": float(np.percentile(comp, 50)),
                    "cycle_us_p99": float(np.percentile(comp, 99)),
                    "cycle_us_max": float(np.max(comp)),
                    "us_per_cycle_with_plant": res.wall_s / n * 1e6,
                    "wki_rho_error_rms_rad": [float(v) for v in np.sqrt(np.mean(err**2, axis=0))],
                    "voluntary_tracking_rms_rad": [
                        float(v)
                        for v in np.sqrt(np.mean((ch["sim_rho_true_rad"][on] - ch["sim_rho_intended_rad"][on]) ** 2, axis=0))
                    ],
                    "trips": sum(e["kind"] == "trip" for e in res.events),
                }
            )
        med = sorted(runs, key=lambda r: r["realtime_factor"])[len(runs) // 2]  # the median run
        configs[name] = {"wki_divisor": div, **med, "realtime_factor_runs": [r["realtime_factor"] for r in runs]}
    main = configs["wki_every_4th_cycle"]  # the engine's default (PipelineConfig.wki_divisor = 4)
    return {
        "bench": "loop",
        "what": "headless full pipeline (WKI, 2x SVR-VME, IO-RAC + BMFLC, safety) + constrained plant 1 kHz",
        "scenario": SCENARIO,
        "sim_seconds_per_run": seconds,
        "repeats": repeats,
        "realtime_factor": main["realtime_factor"],
        "cycle_us_p50": main["cycle_us_p50"],
        "cycle_us_p99": main["cycle_us_p99"],
        "default_config": "wki_every_4th_cycle",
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


def _one_rt(seconds: float, loaded: bool, spin_s: float | None, prog: Any, offset: float, total: float) -> dict[str, Any]:
    sc = _scenario(max(seconds + 10.0, 60.0))
    cpus = sorted(os.sched_getaffinity(0))
    cfg = WorkerConfig(cpu=cpus[-1]) if spin_s is None else WorkerConfig(cpu=cpus[-1], spin_s=spin_s)
    w = EngineWorker(functools.partial(engine_for_scenario, sc.model_dump()), cfg)
    w.start()
    ctx = process_context("benchmarks.runtime")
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
        assert w.ring is not None
        reader = w.ring.reader()
        chunks = []
        base = w.stats()
        t0 = time.monotonic()
        markers = 0
        while time.monotonic() - t0 < seconds:
            if loaded:
                w.marker(f"m{markers}")  # the command path busy too
                markers += 1
            time.sleep(0.05)
            rows, _ = reader.read()
            chunks.append(rows)
            prog(offset + time.monotonic() - t0, total)
        st = w.stats()
        rows, _ = reader.read()
        chunks.append(rows)
        timing = timing_summary(np.vstack(chunks))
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
        "spin_s": cfg.spin_s,
        "seconds": seconds,
        "cycles": cycles,
        "deadline_misses": misses,
        "deadline_miss_fraction": misses / cycles if cycles else None,
        **timing,
        "loop_us_max": st.get("loop_us_max"),
        "rows_read": int(sum(c.shape[0] for c in chunks)),
        "rows_dropped_by_reader": reader.dropped,
        "trips": [e for e in events if e["kind"] == "trip"],
        "markers_sent": markers,
        "load_process": load_out,
        "worker_cpu": cfg.cpu,
        "scheduling": w.scheduling,
        "final_cycles": final.get("cycles"),
    }


def _noise_probe(seconds: float, cpu: int, spin_s: float | None = None, fifo_priority: int | None = None) -> dict[str, Any]:
    """The machine's own floor, measured in a process of its own on the worker's core: a fixed
    ~0.2 ms pure-Python job every 4 ms on absolute deadlines, no engine, no IPC — spinning the
    whole period (``spin_s`` None) or, like the worker, sleeping until ``spin_s`` before each
    deadline; under the default scheduler or at SCHED_FIFO ``fifo_priority``. A job that ends
    after the next deadline is a miss a perfect engine would have had; a job's *lateness* is its
    start minus its deadline."""
    ctx = process_context("benchmarks.runtime")
    q: Any = ctx.Queue()
    p = ctx.Process(target=_noise_main, args=(seconds, cpu, q, spin_s, fifo_priority), daemon=True)
    p.start()
    out: dict[str, Any] = q.get(timeout=seconds + 60)
    p.join(5)
    return out


def _noise_main(seconds: float, cpu: int, q: Any, spin_s: float | None = None, fifo_priority: int | None = None) -> None:
    sched = apply_scheduling(fifo_priority=fifo_priority, cpu=cpu)
    T = 0.004
    n = int(seconds / T)
    work = np.zeros(n)
    lateness = np.zeros(n)
    pc = time.perf_counter
    t_next = pc() + T
    late = 0
    for k in range(n):
        if spin_s is not None:
            wait = t_next - pc() - spin_s
            if wait > 0:
                time.sleep(wait)
        while pc() < t_next:
            pass
        t0 = pc()
        lateness[k] = t0 - t_next
        x = 0.0
        for i in range(4000):
            x += i * 0.5
        work[k] = pc() - t0
        t_next += T
        if pc() > t_next:
            late += 1
        while t_next < pc():
            t_next += T
    w = work * 1e6
    q.put(
        {
            "jobs": n,
            "job_us_p50": float(np.percentile(w, 50)),
            "job_us_p99": float(np.percentile(w, 99)),
            "job_us_max": float(np.max(w)),
            "jobs_longer_than_period": int(np.sum(work > T)),
            "jobs_longer_than_1ms": int(np.sum(work > 0.001)),
            "fraction_longer_than_period": float(np.mean(work > T)),
            "spin_s": spin_s,
            "missed_deadlines": late,
            "miss_fraction": late / n,
            "deadline_miss_fraction": late / n,
            "lateness_us_p99": float(np.percentile(lateness * 1e6, 99)),
            "lateness_us_max": float(np.max(lateness) * 1e6),
            "scheduler": sched.scheduler,
            "priority": sched.priority,
        }
    )


def bench_rt(*, quick: bool = False, progress: Any = None, seconds: float | None = None, load: int = 0) -> dict[str, Any]:
    """Wall-clock 250 Hz loop in the worker (asyncio, absolute deadlines, spin before each
    deadline, BLAS limited to one thread, SCHED_FIFO where permitted), full pipeline armed and
    running against the sim plant; once alone and once with a second process reading the
    telemetry ring and a stream of commands; with ``load`` CPU-burning processes beside it all
    along. Then the machine's floor on the worker's core under the same load, with the default
    scheduler and with SCHED_FIFO. Percentiles are over the measured window (the first second
    after start is left out)."""
    s = float(seconds if seconds is not None else (3.0 if quick else 20.0))
    prog = progress or (lambda d, t: None)
    full = 1.0 / 250.0
    plan = [
        ("default", False, None),
        ("default", True, None),
        ("spin_whole_period", False, full),
        ("spin_whole_period", True, full),
    ]
    runs: dict[str, dict[str, Any]] = {}
    cpus = sorted(os.sched_getaffinity(0))
    total = (len(plan) + 2) * s
    with cpu_burners(load):
        for i, (mode, loaded, spin) in enumerate(plan):
            runs[f"{mode}_{'loaded' if loaded else 'unloaded'}"] = _one_rt(s, loaded, spin, prog, i * s, total)
        floor = {
            "default": _noise_probe(s, cpus[-1], WorkerConfig().spin_s),
            "fifo": _noise_probe(s, cpus[-1], WorkerConfig().spin_s, DEFAULT_RT_PRIORITY),
        }
        prog(total, total)
    default = [runs["default_unloaded"], runs["default_loaded"]]
    sched = runs["default_unloaded"].get("scheduling") or {}
    return {
        "bench": "rt",
        "what": "wall-clock worker loop, full pipeline running on the sim plant, without and with IPC/telemetry load,"
        f" {load} CPU-burning processes beside it",
        "scenario": SCENARIO,
        "scheduler": sched.get("scheduler"),
        "priority": sched.get("priority"),
        "memory_locked": sched.get("memory_locked"),
        "scheduling_warnings": sched.get("warnings", []),
        "load_processes": load,
        "deadline_miss_fraction": max(r["deadline_miss_fraction"] or 0.0 for r in default),
        "start_jitter_us_p99": max(r.get("start_jitter_us_p99", 0.0) for r in default),
        "compute_us_p99": max(r.get("compute_us_p99", 0.0) for r in default),
        "rows_dropped": sum(int(r["rows_dropped_by_reader"]) for r in default),
        "headline": "worst of the two runs with the default WorkerConfig (sleep, then spin spin_s before each deadline)",
        "runs": runs,
        "machine_floor": floor,
        "goal_deadline_miss_fraction": 0.001,
        "goal_start_jitter_us_p99": 200.0,
        "goal_rows_dropped": 0,
        "machine": machine_info(),
    }


def _persist_writer(url: str, seconds: float, prog: Any) -> dict[str, Any]:
    """db.samples.ChunkWriter alone, fed synthetic full-width rows in 50-row batches."""

    n = int(seconds * 250)
    width = TELEMETRY.width
    cyc = TELEMETRY.slices["cycle"].start
    template = np.random.default_rng(0).normal(size=(250, width))
    db = make_engine(url)
    init_db(db)
    run_id = new_run_row(db, {})
    w = ChunkWriter(db, run_id, cycle_col=cyc)
    t_write = 0.0
    checksum = 0.0
    for k in range(0, n, 50):
        rows = template[(k % 250) : (k % 250) + 50].copy()
        rows[:, cyc] = np.arange(k, k + 50)
        checksum += float(rows.sum())
        t0 = time.perf_counter()
        w.add(rows)
        if w.buffered >= 250:
            w.flush()
        t_write += time.perf_counter() - t0
        if k % 25000 == 0:
            prog(k / n)
    t0 = time.perf_counter()
    w.flush()
    t_write += time.perf_counter() - t0
    t0 = time.perf_counter()
    back = stored_summary(db, run_id, cyc)
    t_read = time.perf_counter() - t0
    db.dispose()
    return {
        "what": "ChunkWriter alone: synthetic telemetry rows at 250 Hz (simulated clock), 250-row chunks, read back",
        "run_id": run_id,
        "simulated_seconds": seconds,
        "channels": width,
        "samples_written": n,
        "samples_stored": back["stored"],
        "run_sample_count": back["run"]["sample_count"],
        "samples_lost": n - back["stored"],
        "gaps_or_duplicates": back["gaps"],
        "content_equal": bool(abs(back["sum"] - checksum) <= 1e-6 * max(1.0, abs(checksum))),
        "samples_per_s": n / t_write,
        "ratio_to_250_hz": n / t_write / 250.0,
        "read_samples_per_s": back["stored"] / t_read,
    }


def _persist_service_run(url: str, seconds: float, prog: Any) -> dict[str, Any]:
    """A whole run through the service's path on a simulated clock: the RunSupervisor with a
    headless engine worker (full pipeline, plant at 1 kHz, no sleeping) that runs exactly
    ``seconds`` × 250 cycles, its writer thread draining the shared-memory ring into the
    database as in ``tawe serve``; then every row read back."""

    n = round(seconds * 250)
    cyc = TELEMETRY.slices["cycle"].start
    scenario = load_example("active_fixed")
    scenario["run"]["duration_s"] = seconds
    scenario.setdefault("safety", {})["heartbeat_timeout_s"] = 0.5  # the writer is under test, not this VM's stalls

    def factory(sc: dict[str, Any]) -> EngineWorker:
        return EngineWorker(functools.partial(engine_for_scenario, sc), WorkerConfig(mode="headless", max_cycles=n))

    db = make_engine(url)
    init_db(db)
    run_id = new_run_row(db, scenario)
    sup = RunSupervisor(db, factory)
    t0 = time.perf_counter()
    sup.create(run_id, scenario, {}, None)
    sup.command(run_id, "arm", by="bench")
    sup.command(run_id, "start", by="bench")
    while sup.is_live(run_id):
        time.sleep(0.5)
        latest = sup.active.latest if sup.active is not None else None
        if latest is not None and np.isfinite(latest[cyc]):
            prog(float(latest[cyc]) / n)
    wall = time.perf_counter() - t0
    sup.shutdown()  # returns once the run's end is stored
    back = stored_summary(db, run_id, cyc)
    db.dispose()
    run = back["run"]
    return {
        "what": "a run through server.supervisor.RunSupervisor: headless engine worker (active_fixed scenario), "
        "ring -> writer thread -> database, read back",
        "simulated_seconds": seconds,
        "cycles_run": n,
        "state": run["state"],
        "reason": run["reason"],
        "samples_stored": back["stored"],
        "run_sample_count": run["sample_count"],
        "samples_lost": n - back["stored"],
        "samples_dropped_by_ring": run["timing"].get("samples_dropped"),
        "gaps_or_duplicates": back["gaps"],
        "wall_s": wall,
        "realtime_factor": seconds / wall,
    }


def bench_persist(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Persistence of a run's telemetry at 250 Hz on a simulated clock, one hour (10 min with
    ``quick``) each: (1) the writer alone, for its throughput; (2) a whole run through the
    service's supervisor with a headless engine worker, for every sample stored."""
    import tempfile

    prog = progress or (lambda d, t: None)
    seconds = 600.0 if quick else 3600.0
    with tempfile.TemporaryDirectory() as tmp:
        writer = _persist_writer(f"sqlite:///{tmp}/writer.db", seconds, lambda f: prog(0.1 * f, 1.0))
        size = Path(f"{tmp}/writer.db").stat().st_size
        service = _persist_service_run(f"sqlite:///{tmp}/service.db", seconds, lambda f: prog(0.1 + 0.9 * f, 1.0))
    prog(1.0, 1.0)
    return {
        "bench": "persist",
        "what": "run telemetry into SQLite (WAL) on a simulated clock at 250 Hz: the writer alone, then a whole run through the supervisor",
        "simulated_seconds": seconds,
        "channels": TELEMETRY.width,
        "samples_written": writer["samples_written"],
        "samples_stored": writer["samples_stored"],
        "samples_lost": writer["samples_lost"],
        "samples_per_s": writer["samples_per_s"],
        "ratio_to_250_hz": writer["ratio_to_250_hz"],
        "db_bytes_per_sample": size / max(1, writer["samples_stored"]),
        "writer": writer,
        "service_run": service,
        "goal_ratio_to_250_hz": 20.0,
        "machine": machine_info(),
    }


def bench_service(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """`tawe serve --sim` in its own process; a recording of the active_fixed scenario alone, then
    with ten WebSocket clients at 30 Hz and REST polling (run state every 0.1 s, the newest
    250 samples every 0.5 s). Reports whether every sample was stored and the engine's
    deadline-miss fraction in both."""
    import json
    import threading

    from websockets.sync.client import connect

    prog = progress or (lambda d, t: None)
    seconds = 8.0 if quick else 30.0
    token = "bench-service-admin"
    sc = load_example("active_fixed")
    sc["run"]["duration_s"] = seconds
    out: dict[str, Any] = {}
    with service_process(token) as url:
        port = int(url.rsplit(":", 1)[1])
        with LabClient(url, token) as lab:
            subj = lab.create_subject("BENCH", kind="bench")
            ses = lab.create_session(subj["id"])
            for j, loaded in enumerate((False, True)):
                run = lab.create_run(ses["id"], sc)
                rid = run["id"]
                stop = threading.Event()
                frames: list[int] = []
                polls = [0]

                def ws_client(rid: int = rid, stop: threading.Event = stop, frames: list[int] = frames) -> None:
                    n = 0
                    with connect(f"ws://127.0.0.1:{port}/ws/runs/{rid}/telemetry?hz=30") as ws:
                        ws.send(json.dumps({"token": token}))
                        while not stop.is_set():
                            try:
                                msg = json.loads(ws.recv(timeout=1.0))
                            except TimeoutError:
                                continue
                            except Exception:  # the run ended and the server closed
                                break
                            if not msg.get("active", False):
                                break
                            n += 1
                    frames.append(n)

                def poller(rid: int = rid, stop: threading.Event = stop, polls: list[int] = polls) -> None:
                    with LabClient(url, token) as c2:
                        k = 0
                        while not stop.is_set():
                            r = c2.run(rid)
                            if k % 5 == 0 and r["sample_count"] > 0:
                                c2.samples(rid, start=max(0, r["sample_count"] - 250))
                            polls[0] += 1
                            k += 1
                            time.sleep(0.1)

                threads = [threading.Thread(target=ws_client, daemon=True) for _ in range(10)] if loaded else []
                threads += [threading.Thread(target=poller, daemon=True)] if loaded else []
                lab.arm(rid)
                for t in threads:
                    t.start()
                lab.start(rid)
                t0 = time.monotonic()
                while True:
                    r = lab.run(rid)
                    if r["final"]:
                        break
                    prog(j * seconds + min(seconds, time.monotonic() - t0), 2 * seconds)
                    time.sleep(0.2)
                stop.set()
                for t in threads:
                    t.join(10)
                csv = lab.export_csv(rid).strip().split("\n")
                cyc = np.array([float(line.split(",")[1]) for line in csv[1:]])
                timing = r.get("timing", {})
                cycles = int(timing.get("cycles", 0))
                out["with_clients" if loaded else "alone"] = {
                    "state": r["state"],
                    "reason": r["reason"],
                    "sample_count": r["sample_count"],
                    "engine_cycles": cycles,
                    "samples_lost": cycles - r["sample_count"] if cycles else None,
                    "stored_cycles_contiguous": bool(cyc.size and cyc[0] == 0 and np.all(np.diff(cyc) == 1)),
                    "deadline_miss_fraction": timing.get("deadline_miss_fraction"),
                    "deadline_misses": timing.get("deadline_misses"),
                    "ws_clients": len(frames),
                    "ws_frames_per_client_min": min(frames) if frames else None,
                    "ws_rate_hz_mean": float(np.mean(frames)) / seconds if frames else None,
                    "rest_polls": polls[0],
                }
    return {
        "bench": "service",
        "what": "recording through tawe serve: alone, then with 10 WebSocket clients at 30 Hz and REST polling",
        "seconds": seconds,
        **out,
        "samples_lost": max((v["samples_lost"] or 0) for v in out.values()),
        "deadline_miss_fraction_alone": out["alone"]["deadline_miss_fraction"],
        "deadline_miss_fraction_with_clients": out["with_clients"]["deadline_miss_fraction"],
        "machine": machine_info(),
    }


def _rss_mb(pid: int) -> float:
    """The resident set of process ``pid`` now (MB, from /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_export(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """The memory of a whole run's download: a run of two hours at 250 Hz (ten minutes with
    ``quick``) written with db.samples.ChunkWriter, then `tawe serve` on that database streams
    it as CSV, as Parquet and as /samples JSON while the service's resident set is sampled
    every 20 ms. Goal (issue #21): ≤ 100 MB above the service's idle RSS for each."""
    import tempfile
    import threading

    import httpx

    prog = progress or (lambda d, t: None)
    seconds = 600.0 if quick else 7200.0
    token = "bench-export-admin"
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/export.db"
        written = _persist_writer(url, seconds, lambda f: prog(0.3 * f, 1.0))
        run_id = int(written["run_id"])
        paths = {
            "csv": f"/runs/{run_id}/export?format=csv",
            "parquet": f"/runs/{run_id}/export?format=parquet",
            "samples_json": f"/runs/{run_id}/samples",
        }
        for i, (name, path) in enumerate(paths.items()):
            with started_service(token, db_url=url, with_relay=False) as svc:  # a fresh service per export
                pid = svc.process.pid
                time.sleep(1.0)
                idle = _rss_mb(pid)
                peak = [idle]
                done = threading.Event()

                def sample(peak: list[float] = peak, done: threading.Event = done, pid: int = pid) -> None:
                    while not done.wait(0.02):
                        peak[0] = max(peak[0], _rss_mb(pid))

                t = threading.Thread(target=sample, daemon=True)
                t.start()
                t0 = time.perf_counter()
                size = 0
                with httpx.stream("GET", svc.url + path, headers={"Authorization": f"Bearer {token}"}, timeout=1200.0) as r:
                    status = r.status_code
                    for block in r.iter_bytes():
                        size += len(block)
                done.set()
                t.join()
                out[name] = {
                    "status": status,
                    "bytes": size,
                    "seconds": time.perf_counter() - t0,
                    "idle_rss_mb": idle,
                    "peak_rss_mb": peak[0],
                    "rss_above_idle_mb": peak[0] - idle,
                }
            prog(0.3 + 0.7 * (i + 1) / len(paths), 1.0)
    return {
        "bench": "export",
        "what": "a whole run streamed by `tawe serve` (CSV, Parquet, /samples JSON), the service's RSS sampled every 20 ms",
        "simulated_seconds": seconds,
        "samples": written["samples_stored"],
        "channels": TELEMETRY.width,
        "exports": out,
        "max_rss_above_idle_mb": max(v["rss_above_idle_mb"] for v in out.values()),
        "goal_rss_above_idle_mb": 100.0,
        "machine": machine_info(),
    }
