"""The benchmarks of ``tawe bench NAME`` (docs/benchmarks.md): ``BENCHES`` names each one's module
and function ``bench(*, quick, progress, ...) -> dict``; :func:`bench_function` imports only the one
asked for (their modules import the engine, the service and Playwright: a mistyped name or a bad
option is answered without loading any of them). Above the service and the experiments: the
runtime benchmarks start ``tawe serve`` and drive Chromium."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

__all__ = ["BENCHES", "bench_function"]

BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("benchmarks.components", "bench_sim"),
    "wki": ("benchmarks.components", "bench_wki"),
    "vme": ("benchmarks.components", "bench_vme"),
    "control": ("benchmarks.components", "bench_control"),
    "loop": ("benchmarks.runtime", "bench_loop"),
    "rt": ("benchmarks.runtime", "bench_rt"),
    "persist": ("benchmarks.runtime", "bench_persist"),
    "service": ("benchmarks.runtime", "bench_service"),
    "estop": ("benchmarks.estop", "bench_estop"),
    "export": ("benchmarks.runtime", "bench_export"),
    "study": ("benchmarks.study", "bench_study"),
}


def bench_function(name: str) -> Callable[..., dict[str, Any]]:
    """The benchmark ``name`` (a key of :data:`BENCHES`)."""
    module, function = BENCHES[name]
    fn: Callable[..., dict[str, Any]] = getattr(importlib.import_module(module), function)
    return fn
