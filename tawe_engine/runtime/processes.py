"""How the engine's processes are started: the engine worker and its heartbeat relay, and the
lab's helper processes (the emulated rig, the device emulators, benchmark load).

They are forked from a *process server* (multiprocessing's ``forkserver``): a single-threaded
Python started once per parent process, at the first call, that has imported the engine and the
modules named by that first caller already. A child then starts in a fraction of a second
instead of importing numpy, scipy, numba and the engine again (about 1.5 s on the 2-core
development VM, docs/architecture.md), and, as with ``spawn``, it inherits nothing of the caller
(its threads, its event loop, its database connections). Where there is no forkserver (not
POSIX) it is ``spawn``.

The server keeps the environment of its start, so it starts with BLAS and OpenMP limited to one
thread (``THREAD_ENV``, set before numpy loads there): every child runs single-threaded numerics,
and one process never competes with the 250 Hz loop for cores with its own thread pool. Modules
the first caller did not name are imported by each child that needs them (correct, only slower).
The server ends when its parent process does; a child's ``os.getppid()`` is the server's pid.
It starts under the default scheduler on every core, whatever its starter runs with.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.forkserver
import os
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.context import ForkServerContext, SpawnContext

from tawe_engine.runtime.scheduling import kept_scheduling

__all__ = ["THREAD_ENV", "one_thread_numerics", "process_context"]

THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextmanager
def one_thread_numerics() -> Iterator[None]:
    """``THREAD_ENV`` set to 1 in this process's environment for the block, then restored."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    for k in THREAD_ENV:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def process_context(*preload: str) -> ForkServerContext | SpawnContext:
    """The multiprocessing context to start engine and helper processes with (module docstring);
    ``preload``: modules the process server imports when this call starts it (the engine's
    runtime is always among them)."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    modules = ["tawe_engine.runtime.worker"]
    modules += [m for m in preload if m not in modules]
    ctx.set_forkserver_preload(modules)  # read when the server starts; a running server keeps its own
    with one_thread_numerics(), _ordinary_scheduling():
        mp.forkserver.ensure_running()
    return ctx


@contextmanager
def _ordinary_scheduling() -> Iterator[None]:
    """The default scheduler on every core for the block, then as before: the process server
    inherits the scheduling of the process that starts it, and every child inherits the
    server's, so a pinned real-time caller would otherwise pin all of them to its core."""
    with kept_scheduling():
        try:
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        except (AttributeError, OSError):
            pass
        yield
