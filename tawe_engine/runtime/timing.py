"""Timing of the engine worker's loop: counters kept in the loop, O(1) per cycle, and
percentiles computed by readers from the telemetry rows."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tawe_engine.telemetry import TELEMETRY

__all__ = ["TimingStats", "timing_summary"]


class TimingStats:
    """Counters and maxima kept by the worker, O(1) per cycle and per report (percentiles are
    computed by readers from the telemetry rows, see :func:`timing_summary`, so the loop never
    sorts arrays between deadlines)."""

    def __init__(self) -> None:
        self.n = 0
        self.misses = 0
        self.skipped = 0
        self.loop_max = 0.0  # start -> end of the whole cycle, incl. the sim plant and IPC
        self.jitter_max = 0.0

    def add(self, loop_s: float, jitter: float) -> None:
        self.n += 1
        if loop_s > self.loop_max:
            self.loop_max = loop_s
        if jitter > self.jitter_max:
            self.jitter_max = jitter

    def summary(self) -> dict[str, float | int]:
        return {
            "cycles": self.n,
            "deadline_misses": self.misses,
            "skipped_deadlines": self.skipped,
            "deadline_miss_fraction": self.misses / self.n if self.n else 0.0,
            "loop_us_max": self.loop_max * 1e6,
            "start_jitter_us_max": self.jitter_max * 1e6,
        }


def timing_summary(rows: NDArray[np.float64]) -> dict[str, float]:
    """Percentiles of the per-cycle timing channels of telemetry rows (n, width): measured
    period, compute (sensor read -> actuator write) and start jitter, in µs."""
    ch = TELEMETRY.unpack(rows)
    out: dict[str, float] = {}
    for key, name in (("period_s", "period"), ("compute_s", "compute"), ("jitter_s", "start_jitter")):
        v = ch[key][np.isfinite(ch[key])] * 1e6
        if v.size:
            out[f"{name}_us_p50"] = float(np.percentile(v, 50))
            out[f"{name}_us_p99"] = float(np.percentile(v, 99))
            out[f"{name}_us_max"] = float(np.max(v))
    return out
