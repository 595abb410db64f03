"""Benchmarks (``tawe bench NAME``): each returns a JSON-ready dict with the machine facts."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.signals import quasi_periodic
from tawe_lab.machine import machine_info

__all__ = ["BENCHES", "bench_sim"]


def _pin_one_core() -> int | None:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return core
    return None


def _baseline_reduced_numpy(exc: Excitation, seconds: float) -> float:
    """Real-time factor of the straightforward numpy path: the reduced model, closing the
    chain at every RK4 stage (the cross-check's plant B), with the same user PID and tremor."""
    model = ControlTargetingModel()
    g = PlantConfig().user_pid
    kp, ki, kd = (np.asarray(v) for v in (g.kp, g.ki, g.kd))
    r0, rd0, _ = exc.reference(0.0)
    x = np.concatenate([r0, rd0, np.zeros(2)])
    dt = 1e-3

    def f(t: float, x: np.ndarray) -> np.ndarray:
        r, rd, _ = exc.reference(t)
        tau = np.zeros(2)
        for c in exc.tremor:
            tau[c.dof] += c.amplitude_nm * np.sin(2 * np.pi * c.freq_hz * t + c.phase_rad)
        u = -kp * (x[:2] - r) - ki * x[4:] - kd * (x[2:4] - rd) + tau
        T = model.evaluate(x[:2], x[2:4])
        return np.concatenate([x[2:4], T.accel(u, np.zeros(2)), x[:2] - r])

    n = int(seconds / dt)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return (n * dt) / (time.perf_counter() - t0)


def bench_sim(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Real-time factor of the constrained plant alone: 1 kHz RK4, user PID on, exoskeleton
    unpowered, voluntary motion plus 4-5 Hz tremor, stepped 4 plant steps per 250 Hz cycle.
    The median of three 20 s runs (one with ``quick``) is reported."""
    core = _pin_one_core()
    seconds = 5.0 if quick else 20.0
    rng = np.random.default_rng(0)
    f = np.linspace(0.2, 0.4, 5)
    ref = quasi_periodic(rng, [list(f), list(f)], [0.4, 0.2])
    exc = Excitation(
        ref_freq_hz=ref.freq_hz,
        ref_a=ref.a,
        ref_b=ref.b,
        tremor=(TremorComponent(0, 5.0, 0.15), TremorComponent(1, 4.0, 0.1)),
    )
    pl = TawePlant(config=PlantConfig(rate_hz=1000.0), excitation=exc)
    r0, rd0, _ = exc.reference(0.0)
    pl.reset(r0, rd0)
    pl.step(4)  # compile / load the kernels outside the timed region
    repeats = 1 if quick else 3
    n_cycles = int(seconds * 250)
    prog = progress or (lambda d, t: None)
    rtfs = []
    for rep in range(repeats):
        pl.reset(r0, rd0)
        t0 = time.perf_counter()
        for k in range(n_cycles):
            pl.step(4)
            if (k + 1) % 250 == 0:
                prog(rep * seconds + (k + 1) / 250.0, repeats * seconds)
        rtfs.append(n_cycles * 4 * pl.dt / (time.perf_counter() - t0))
    rtf = float(np.median(rtfs))
    sim_s = n_cycles * 4 * pl.dt
    wall = sim_s / rtf
    base_rtf = _baseline_reduced_numpy(exc, 0.1 if quick else 0.5)
    return {
        "bench": "sim",
        "what": "constrained TAWE plant alone, RK4 1 kHz, user PID on, exoskeleton unpowered",
        "sim_seconds": sim_s,
        "wall_seconds": wall,
        "repeats": repeats,
        "realtime_factor": rtf,
        "realtime_factor_runs": rtfs,
        "us_per_plant_step": wall / (n_cycles * 4) * 1e6,
        "goal_realtime_factor": 20.0,
        "baseline": "numpy control-targeting model (eq. 2.45) integrated directly, same RK4 and inputs",
        "baseline_realtime_factor": base_rtf,
        "speedup_vs_baseline": rtf / base_rtf,
        "pinned_core": core,
        "machine": machine_info(),
    }


BENCHES: dict[str, Callable[..., dict[str, Any]]] = {"sim": bench_sim}
