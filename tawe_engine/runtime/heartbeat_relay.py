"""The heartbeat relay of an engine worker: a process of its own (tawe_engine.runtime.worker)."""

from __future__ import annotations

import os
import signal
import time
from multiprocessing.connection import Connection

from tawe_engine.runtime.messages import Heartbeat
from tawe_engine.runtime.scheduling import apply_scheduling, raise_priority

__all__ = ["heartbeat_relay"]


def heartbeat_relay(
    to_worker: Connection, pings: Connection, interval_s: float, hang_timeout_s: float, rt_priority: int | None
) -> None:
    """A tiny process that sends the worker a heartbeat every ``interval_s`` while the service
    exists and has pinged it within ``hang_timeout_s``. It does not share the service's
    interpreter lock, so a busy service does not look dead; a dead service (its ping pipe at
    EOF, or this process re-parented: checked every interval) or one hung for ``hang_timeout_s``
    stops the heartbeat, and the worker goes safe 100 ms later. A "silence" message stops it at
    once (fault injection). SCHED_FIFO at ``rt_priority`` (above the service, below the worker)
    when permitted, else niceness −10."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C for the service: the service's end ends this
    if rt_priority is None or not apply_scheduling(fifo_priority=rt_priority).realtime:
        raise_priority(-10)
    parent = os.getppid()  # the service's process server (tawe_engine.runtime.processes), which ends with it
    last_ping = time.monotonic()
    silent = False
    while os.getppid() == parent:
        try:
            while pings.poll():
                msg = pings.recv()
                last_ping = time.monotonic()
                if msg == "silence":
                    silent = True
        except (EOFError, OSError):
            return  # the service closed its end
        if not silent and time.monotonic() - last_ping <= hang_timeout_s:
            try:
                to_worker.send(Heartbeat())
            except (BrokenPipeError, OSError):
                return  # the worker is gone
        time.sleep(interval_s)
