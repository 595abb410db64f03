"""Real-time scheduling of the engine's processes (DESIGN.md §8, docs/engine.md "Real time").

The 250 Hz loop meets its deadlines under load only when the kernel runs it before everything
else: the first-in-first-out real-time policy (SCHED_FIFO, priority 1-99 above every normal
process), its memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault on the way)
and one core of its own. That is what real-time robot stacks do (ros2_control's
realtime_tools). Where it is not permitted (no root, no CAP_SYS_NICE or ``rtprio`` limit,
RLIMIT_MEMLOCK too small, a container without a real-time budget) the process runs as before
and :func:`apply_scheduling` says what it could not do; :class:`Scheduling` is what the kernel
reports afterwards, for /health, the run records and the benchmarks.

The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 950 ms of every second by
default) still lets normal processes run 5 % of each second on a core a real-time process keeps
busy; the worker sleeps part of every cycle anyway.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

__all__ = [
    "DEFAULT_RT_PRIORITY",
    "Scheduling",
    "apply_scheduling",
    "current_scheduling",
    "kept_scheduling",
    "raise_priority",
    "realtime_section",
]

DEFAULT_RT_PRIORITY = 80  # the engine's loop (and what stands for it in measurements); relay 70, emulators 60
_MCL_CURRENT, _MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux
_POLICY_NAMES = {
    getattr(os, "SCHED_OTHER", 0): "other",
    getattr(os, "SCHED_FIFO", 1): "fifo",
    getattr(os, "SCHED_RR", 2): "rr",
    getattr(os, "SCHED_BATCH", 3): "batch",
    getattr(os, "SCHED_IDLE", 5): "idle",
}


@dataclass(frozen=True)
class Scheduling:
    """How a process is scheduled, as the kernel reports it. ``scheduler``: "fifo" (real time)
    or "other" (the default); ``priority``: the real-time priority (0 under the default);
    ``niceness``; ``cpus``: the cores it may run on; ``memory_locked``: mlockall succeeded;
    ``warnings``: what was asked for and not permitted."""

    scheduler: str
    priority: int
    niceness: int
    cpus: tuple[int, ...]
    memory_locked: bool = False
    warnings: tuple[str, ...] = ()

    @property
    def realtime(self) -> bool:
        return self.scheduler in ("fifo", "rr")

    def as_dict(self) -> dict[str, object]:
        return {
            "scheduler": self.scheduler,
            "priority": self.priority,
            "niceness": self.niceness,
            "cpus": list(self.cpus),
            "memory_locked": self.memory_locked,
            "warnings": list(self.warnings),
        }


def current_scheduling(*, memory_locked: bool = False, warnings: tuple[str, ...] = ()) -> Scheduling:
    """This process's scheduling now (``memory_locked`` and ``warnings`` as the caller knows them)."""
    try:
        policy = os.sched_getscheduler(0)
        priority = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        policy, priority = 0, 0
    try:
        cpus = tuple(sorted(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        cpus = ()
    try:
        niceness = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):
        niceness = 0
    return Scheduling(_POLICY_NAMES.get(policy, str(policy)), priority, niceness, cpus, memory_locked, warnings)


def _lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE); None when done, else why not. Only where later
    allocations cannot fail for it: as root or with an unlimited RLIMIT_MEMLOCK (with a finite
    limit, MCL_FUTURE would turn an allocation past it into an error inside the loop)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if os.geteuid() != 0 and soft != resource.RLIM_INFINITY:
        return f"memory not locked: RLIMIT_MEMLOCK is {soft} bytes (set memlock unlimited, docs/hardware.md)"
    name = ctypes.util.find_library("c")
    if name is None:
        return "memory not locked: no C library found"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return f"memory not locked: mlockall failed ({os.strerror(ctypes.get_errno())})"
    return None


def apply_scheduling(*, fifo_priority: int | None, cpu: int | None = None, lock_memory: bool = False) -> Scheduling:
    """Pin this process to ``cpu`` (-1: the last core it may use; None: leave it), switch it to
    SCHED_FIFO at ``fifo_priority`` (1-99; None: leave the policy) and, with ``lock_memory``,
    lock its memory. Each step is best effort; what was not permitted is in ``warnings``."""
    warnings: list[str] = []
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            allowed = sorted(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {allowed[-1] if cpu < 0 else cpu})
        except (OSError, IndexError) as err:
            warnings.append(f"not pinned to core {cpu}: {err}")
    if fifo_priority is not None:
        if not 1 <= fifo_priority <= 99:
            raise ValueError(f"a SCHED_FIFO priority is 1..99, not {fifo_priority}")
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
        except (AttributeError, OSError) as err:
            reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
            warnings.append(
                f"SCHED_FIFO {fifo_priority} not permitted ({reason}): the default scheduler, deadlines not protected from load"
                " (grant rtprio, docs/hardware.md)"
            )
    locked = False
    if lock_memory:
        why = _lock_memory()
        locked = why is None
        if why is not None:
            warnings.append(why)
    return current_scheduling(memory_locked=locked, warnings=tuple(warnings))


def raise_priority(nice: int) -> bool:
    """Run this process at niceness ``nice`` (absolute, unlike ``os.nice``: a worker started by a
    service that raised its own priority lands where it is configured, not below it) when that
    is higher than the present priority and permitted; True when done. The order on one machine:
    engine worker and heartbeat relay −10, service −9 (``tawe serve --nice``), everything else
    (under the default scheduler: real-time processes come before all of them, see above)."""
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) <= nice:
            return False
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return True
    except (OSError, AttributeError):  # not permitted for this user (or not POSIX): as it is
        return False


@contextmanager
def kept_scheduling() -> Iterator[None]:
    """This process's policy, priority and cores as they are now, put back when the block ends
    (best effort; nothing to keep where they cannot be read)."""
    try:
        policy, param, cpus = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    except (AttributeError, OSError):
        yield
        return
    try:
        yield
    finally:
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass


@contextmanager
def realtime_section(fifo_priority: int, cpu: int | None = -1) -> Iterator[Scheduling]:
    """:func:`apply_scheduling` (no memory locking) for the block, then this process's policy,
    priority and cores as they were (a measurement that stands for the engine's real-time path,
    run from a command-line process)."""
    with kept_scheduling():
        yield apply_scheduling(fifo_priority=fifo_priority, cpu=cpu)
