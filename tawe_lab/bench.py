"""Benchmarks (``tawe bench NAME``): each returns a JSON-ready dict with the machine facts."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent
from tawe_engine.signals import quasi_periodic
from tawe_lab.machine import machine_info

__all__ = ["BENCHES", "bench_sim"]


def _pin_one_core() -> int | None:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return core
    return None


def bench_sim(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Real-time factor of the constrained plant alone: 1 kHz RK4, user PID on, exoskeleton
    unpowered, voluntary motion plus 3-6 Hz tremor, stepped 4 plant steps per 250 Hz cycle."""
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
    n_cycles = int(seconds * 250)
    prog = progress or (lambda d, t: None)
    t0 = time.perf_counter()
    for k in range(n_cycles):
        pl.step(4)
        if (k + 1) % 250 == 0:
            prog((k + 1) / 250.0, seconds)
    wall = time.perf_counter() - t0
    sim_s = n_cycles * 4 * pl.dt
    return {
        "bench": "sim",
        "what": "constrained TAWE plant alone, RK4 1 kHz, user PID on, exoskeleton unpowered",
        "sim_seconds": sim_s,
        "wall_seconds": wall,
        "realtime_factor": sim_s / wall,
        "us_per_plant_step": wall / (n_cycles * 4) * 1e6,
        "goal_realtime_factor": 20.0,
        "pinned_core": core,
        "machine": machine_info(),
    }


BENCHES: dict[str, Callable[..., dict[str, Any]]] = {"sim": bench_sim}
