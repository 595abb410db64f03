"""The engine worker's configuration (tawe_engine.runtime.worker), shared by its parent's
handle, its loop and its heartbeat relay."""

from __future__ import annotations

import signal
from dataclasses import dataclass
from typing import Literal

from tawe_engine.errors import TaweError
from tawe_engine.runtime.scheduling import DEFAULT_RT_PRIORITY

__all__ = ["ESTOP_SIGNAL", "RELAY_PRIORITY_BELOW_WORKER", "WorkerConfig", "WorkerError"]


RELAY_PRIORITY_BELOW_WORKER = 10  # the heartbeat relay runs SCHED_FIFO this far below the worker
ESTOP_SIGNAL = signal.SIGUSR1  # trips the engine like an e-stop message (sent by server.estop_relay)


class WorkerError(TaweError, RuntimeError):
    """The worker refused a request, died, or did not answer in time."""


@dataclass(frozen=True)
class WorkerConfig:
    rate_hz: float = 250.0
    mode: Literal["realtime", "headless"] = "realtime"
    spin_s: float = 0.0005  # busy-wait this long before each deadline (asyncio sleeps the rest; docs/engine.md)
    ring_capacity: int = 250 * 60  # one minute of rows
    heartbeat_interval_s: float = 0.02
    hang_timeout_s: float = 1.0  # the relay stops the heartbeat when the parent has not pinged it this long
    check_heartbeat: bool = True
    stats_interval_s: float = 0.5
    cpu: int | None = -1  # pin the worker to this core (-1: the last allowed core; None: no pinning)
    rt_priority: int | None = (
        DEFAULT_RT_PRIORITY  # SCHED_FIFO priority of the loop (1-99) when permitted; None: the default scheduler
    )
    lock_memory: bool = True  # mlockall before the first deadline when permitted (tawe_engine.runtime.scheduling)
    nice: int = -10  # niceness (absolute) when permitted; what counts where SCHED_FIFO is not granted
    max_cycles: int | None = None  # stop by itself after this many cycles (benchmarks, tests)
    exit_grace_s: float = 1.0  # after the parent died: keep the ring mapped this long, then exit
    warm_up_cycles: int = 600  # run a throwaway engine this long first: every kernel compiled or loaded
    gc_slack_s: float = 0.002  # collect garbage (generation 0) only with this much time to the next deadline

    def __post_init__(self) -> None:
        if self.rt_priority is not None and not 1 + RELAY_PRIORITY_BELOW_WORKER <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority must be {1 + RELAY_PRIORITY_BELOW_WORKER}..99 or None, not {self.rt_priority}")
