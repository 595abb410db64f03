"""The benchmarks of ``tawe bench NAME`` (docs/benchmarks.md): ``BENCHES`` maps each name to its
``bench(*, quick, progress, ...) -> dict``. Above the service and the experiments: the runtime
benchmarks start ``tawe serve`` and drive Chromium."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from benchmarks.components import bench_control, bench_sim, bench_vme, bench_wki
from benchmarks.estop import bench_estop
from benchmarks.runtime import bench_export, bench_loop, bench_persist, bench_rt, bench_service

__all__ = ["BENCHES"]

BENCHES: dict[str, Callable[..., dict[str, Any]]] = {
    "sim": bench_sim,
    "wki": bench_wki,
    "vme": bench_vme,
    "control": bench_control,
    "loop": bench_loop,
    "rt": bench_rt,
    "persist": bench_persist,
    "service": bench_service,
    "estop": bench_estop,
    "export": bench_export,
}
