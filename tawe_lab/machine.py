"""Facts about the machine a figure was measured on (reported with every benchmark)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import metadata

__all__ = ["machine_info", "pin_one_core", "software_version"]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def software_version() -> str:
    """The installed tawe-lab's version ("unknown" when run from a tree that is not installed)."""
    try:
        return metadata.version("tawe-lab")
    except metadata.PackageNotFoundError:
        return "unknown"


def machine_info() -> dict[str, object]:
    """CPU model, core count, Python and key package versions."""
    versions = {}
    for pkg in ("numpy", "numba", "scipy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = "missing"
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return {
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": versions,
    }


def pin_one_core(core: int | None = None) -> int | None:
    """Pin this process to one core (the lowest allowed one by default); returns it."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = os.sched_getaffinity(0)
    c = min(allowed) if core is None or core not in allowed else core
    os.sched_setaffinity(0, {c})
    return c


MAX_LOAD_PROCESSES = 64


@contextmanager
def cpu_burners(n: int) -> Iterator[int]:
    """``n`` (0..MAX_LOAD_PROCESSES) processes that each burn a core for the block (pure Python,
    not pinned, the default scheduler): the load of `--load N` (tawe bench rt | estop, tawe
    devices selftest)."""
    if not 0 <= n <= MAX_LOAD_PROCESSES:
        raise ValueError(f"load must be 0..{MAX_LOAD_PROCESSES} processes, not {n}")
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield n
    finally:
        for p in procs:
            p.kill()
            p.wait()
