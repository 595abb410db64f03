"""The engine worker: a process (forked from a preloaded process server) running the 250 Hz cycle on an asyncio loop with
absolute deadlines (DESIGN.md §2, §8).

Parent side, :class:`EngineWorker`::

    w = EngineWorker(setup, WorkerConfig(mode="realtime"))   # setup: picklable () -> Engine
    w.start()                      # spawns; returns when the worker's engine is ready
    w.command("arm"); w.command("start"); w.estop("why")
    w.update_parameters({"controller.k_chi": [0.3, 0.3]}); w.marker("block 1")
    reader = w.ring.reader()       # telemetry rows (tawe_engine.telemetry.TELEMETRY layout)
    w.events(), w.stats()          # events so far, timing statistics
    w.stop()

Messages on one duplex pipe, tuples ``(kind, id, payload)``: parent → worker ``command``,
``parameters``, ``marker``, ``heartbeat``, ``stats``, ``shutdown``; worker → parent ``ready``,
``reply`` (id, ok, state or error text), ``events``, ``stats``, ``heartbeat``, ``fatal``. The parent's
handle receives on a background thread and, from another, pings a heartbeat *relay* process and
heartbeats the worker every ``heartbeat_interval_s``; the relay (:func:`_heartbeat_relay`, its own
process, so the service's interpreter lock cannot delay it) heartbeats the worker while the
parent exists and has pinged it within ``hang_timeout_s``. Telemetry never goes through the pipe:
one fixed-layout row per cycle into the shared-memory ring (:mod:`tawe_engine.runtime.ring`).

Worker loop, per cycle k with deadline t_k = t_0 + k·T (absolute, so errors do not accumulate):
sleep with asyncio until ``spin_s`` before t_k (the event loop's timer is ~1 ms coarse), spin
the rest; apply every command that arrived (so an e-stop acts on the next cycle after it
arrives, and is answered once that cycle's step has switched torque off, with its wall-clock
instant); run :meth:`Engine.step` with the measured period, the heartbeat age and the run of
missed deadlines; publish the row. A cycle that ends after the next deadline is a *miss*; the
deadlines it overran are skipped (counted), never run late in a burst. ``mode="headless"`` runs
lock-step without sleeping (the period passed in is the nominal one).

Failing safe: the engine's supervisor trips on heartbeat loss (no message from the parent for
SafetyLimits.heartbeat_timeout_s, counted in executed cycles so that a stall of the whole machine,
which stops this loop as well, does not count as a silent parent) and on repeated misses; the worker also checks that its
parent still exists (a SIGKILLed parent is noticed within one cycle through ``os.getppid``),
then trips, writes a last frame with torque off, shuts the devices down and exits; SIGTERM and
SIGINT do the same (trip with the signal's name, a last frame with torque off, devices shut down,
"stopped" sent). :data:`ESTOP_SIGNAL` (SIGUSR1, from the service's E-STOP relay) trips the next
cycle as an e-stop message would, and the loop goes on. BLAS/OpenMP
threads are limited to one in the worker (set in its environment before numpy loads).
"""

from __future__ import annotations

import asyncio
import functools
import gc
import itertools
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import TaweError
from tawe_engine.runtime.engine import Engine
from tawe_engine.runtime.processes import one_thread_numerics, process_context
from tawe_engine.runtime.ring import TelemetryRing
from tawe_engine.runtime.scheduling import (
    DEFAULT_RT_PRIORITY,
    Scheduling,
    apply_scheduling,
    current_scheduling,
    raise_priority,
)
from tawe_engine.telemetry import TELEMETRY

__all__ = [
    "ESTOP_SIGNAL",
    "RELAY_PRIORITY_BELOW_WORKER",
    "EngineWorker",
    "TimingStats",
    "WorkerConfig",
    "WorkerError",
    "timing_summary",
]


RELAY_PRIORITY_BELOW_WORKER = 10  # the heartbeat relay runs SCHED_FIFO this far below the worker
ESTOP_SIGNAL = signal.SIGUSR1  # trips the engine like an e-stop message (sent by server.estop_relay)


class WorkerError(TaweError, RuntimeError):
    """The worker refused a request, died, or did not answer in time."""


@dataclass(frozen=True)
class WorkerConfig:
    rate_hz: float = 250.0
    mode: Literal["realtime", "headless"] = "realtime"
    spin_s: float = 0.003  # busy-wait this long before each deadline (asyncio sleeps the rest; docs/engine.md)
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


# --------------------------------------------------------------------------- worker process


class _Worker:
    def __init__(
        self,
        engine: Engine,
        conn: Connection,
        ring: TelemetryRing,
        cfg: WorkerConfig,
        hb_conn: Connection | None = None,
        scheduling: Scheduling | None = None,
        signals: list[str] | None = None,
        relayed: list[float] | None = None,
    ) -> None:
        self.engine = engine
        self.scheduling = scheduling or current_scheduling()
        self.conn = conn
        self.hb_conn = hb_conn
        self.ring = ring
        self.cfg = cfg
        self.inbox: deque[tuple[str, int, Any]] = deque()
        self.stats = TimingStats()
        self.running = True
        self.signals = signals if signals is not None else []  # SIGTERM / SIGINT received: go safe, then end
        self.relayed = relayed if relayed is not None else []  # ESTOP_SIGNAL received (the E-STOP relay): go safe
        self.safe_since: float | None = None  # wall-clock end of the cycle that switched torque off (None: on)
        self.ppid = os.getppid()
        self.parent_gone = False
        self.miss_streak = 0
        self.cycles_since_hb = 0
        self.estop_acks: list[tuple[int, int]] = []  # (message id, cycle) of e-stops applied this cycle

    def _on_readable(self) -> None:
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                self.cycles_since_hb = 0  # any message proves the parent is alive
                if msg[0] != "heartbeat":
                    self.inbox.append(msg)
        except (EOFError, OSError):
            self.parent_gone = True
        if self.hb_conn is not None:
            try:
                while self.hb_conn.poll():
                    self.hb_conn.recv()
                    self.cycles_since_hb = 0
            except (EOFError, OSError):
                self.hb_conn = None  # the relay is gone: from now on only the parent's own messages count

    def _send(self, *msg: Any) -> None:
        if self.parent_gone:
            return
        try:
            self.conn.send(msg)
        except (BrokenPipeError, OSError):
            self.parent_gone = True

    def _ack_estops(self) -> None:
        """Answer the e-stops of this cycle: its step has tripped the pipeline and switched the
        servos' torque off (or found it off). ``safe_epoch`` is that instant on the wall clock, so
        a client on this machine can measure key press -> safe without the way back; when torque
        was off already (another e-stop, the relay's, a trip), the instant it went off."""
        state, safe_epoch = self.engine.pipeline.state.name.lower(), self.safe_since or time.time()
        for mid, cycle in self.estop_acks:
            self._send("reply", mid, True, {"state": state, "cycle": cycle, "safe_epoch": safe_epoch})
        self.estop_acks.clear()

    def _apply(self) -> None:
        pl = self.engine.pipeline
        while self.inbox:
            kind, mid, payload = self.inbox.popleft()
            try:
                if kind == "command":
                    if payload["name"] == "estop":
                        pl.trip("estop", {"reason": str(payload.get("reason", "operator"))})
                        self.estop_acks.append((mid, pl.cycle_index))  # answered once this cycle has switched torque off
                        continue
                    else:
                        pl.command(payload["name"], cause=str(payload.get("by", "operator")))
                elif kind == "parameters":
                    pl.update_parameters(payload)
                elif kind == "marker":
                    pl.marker(str(payload))
                elif kind == "stats":
                    self._send("stats", mid, {**self.stats.summary(), "state": pl.state.name.lower(), "fault": pl.fault})
                    continue
                elif kind == "shutdown":
                    self.running = False
                self._send("reply", mid, True, {"state": pl.state.name.lower(), "cycle": pl.cycle_index})
            except TaweError as err:  # refused: the reason goes back, the loop goes on
                self._send("reply", mid, False, str(err))

    def _flush_events(self) -> None:
        ev = self.engine.pipeline.events
        if ev:
            self._send("events", 0, [e.as_dict() for e in ev])
            ev.clear()

    def _check_parent(self) -> None:
        if not self.parent_gone and os.getppid() != self.ppid:
            self.parent_gone = True
        if self.parent_gone and self.engine.pipeline.state.torque_enabled:
            self.engine.pipeline.trip("heartbeat", {"reason": "parent process gone"})

    async def run(self) -> None:
        # the cycle allocates little; keep the collector out of it: everything built so far is
        # frozen, automatic collection is off, and generation 0 is collected in the slack
        # before a deadline when there is time for it
        gc.collect()
        gc.freeze()
        gc.disable()
        loop = asyncio.get_running_loop()
        loop.add_reader(self.conn.fileno(), self._on_readable)
        cfg = self.cfg
        T = 1.0 / cfg.rate_hz
        realtime = cfg.mode == "realtime"
        pc = time.perf_counter
        t_next = pc() + T
        last_start = t_next - T
        next_stats = pc() + cfg.stats_interval_s
        gone_at: float | None = None
        self._send(
            "ready", 0, {"ring": self.ring.name, "signature": TELEMETRY.signature, "scheduling": self.scheduling.as_dict()}
        )
        while self.running:
            if realtime:
                wait = t_next - pc() - cfg.spin_s
                if wait > cfg.gc_slack_s and self.stats.n % 50 == 0:
                    gc.collect(0)
                    wait = t_next - pc() - cfg.spin_s
                if wait > 0:
                    await asyncio.sleep(wait)
                while pc() < t_next:
                    pass
                start = pc()
                jitter = start - t_next
                period = start - last_start
            else:
                if self.stats.n % 25 == 0:
                    await asyncio.sleep(0)
                    gc.collect(0)
                start = pc()
                jitter, period = 0.0, T
            last_start = start
            self._on_readable()  # also when overruns left no time to sleep (heartbeats, commands)
            self._check_parent()
            self._apply()
            if self.relayed:  # the E-STOP relay (server.estop_relay): torque off on this cycle
                self.relayed.clear()
                self.engine.pipeline.trip("estop", {"reason": "E-STOP relay (signal from the service's relay)"})
            if self.signals and self.running:
                # torque off on this cycle (its frame records it), devices shut down after the loop
                self.engine.pipeline.trip("estop", {"reason": f"{self.signals[0]} received by the engine worker"})
                self.running = False
            # heartbeat age in executed cycles: a stall of the whole machine stops this loop too
            # and is not a lost heartbeat; a silent parent while the engine runs is
            hb_age = self.cycles_since_hb * T if (cfg.check_heartbeat and realtime) else 0.0
            self.cycles_since_hb += 1
            row = self.engine.step(period if realtime else T, hb_age, self.miss_streak, jitter)
            self.ring.push(row)
            if self.engine.pipeline.state.torque_enabled:
                self.safe_since = None
            elif self.safe_since is None:
                self.safe_since = time.time()
            if self.estop_acks:
                self._ack_estops()
            end = pc()
            self.stats.add(end - start, jitter)
            self._flush_events()
            if realtime:
                t_next += T
                if end > t_next:
                    self.stats.misses += 1
                    self.miss_streak += 1
                    while t_next < end:  # skip the overrun deadlines, do not run them late
                        t_next += T
                        self.stats.skipped += 1
                else:
                    self.miss_streak = 0
            if end >= next_stats:
                next_stats = end + cfg.stats_interval_s
                self._send("stats", 0, self.stats.summary())
                self._send("heartbeat", 0, end)
            if cfg.max_cycles is not None and self.stats.n >= cfg.max_cycles:
                self.running = False
            if self.parent_gone:
                gone_at = end if gone_at is None else gone_at
                if not self.engine.pipeline.state.torque_enabled and end - gone_at >= cfg.exit_grace_s:
                    self.running = False
        loop.remove_reader(self.conn.fileno())
        gc.enable()


def _worker_main(
    setup: Callable[[], Engine],
    conn: Connection,
    cfg: WorkerConfig,
    hb_conn: Connection | None = None,
    warm_up: Callable[[], Engine] | None = None,
) -> None:
    # SIGTERM and SIGINT (a Ctrl-C in the service's terminal reaches this process group too) end
    # the worker the safe way: the next cycle trips (torque off, recorded in its frame), the loop
    # ends and the devices are shut down; one that arrives during set-up acts on the first cycle
    # ESTOP_SIGNAL (SIGUSR1) from the E-STOP relay trips the same way, and the loop goes on
    received: list[str] = []
    relayed: list[float] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signal.Signals(signum).name)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    signal.signal(ESTOP_SIGNAL, lambda _s, _f: relayed.append(time.time()))
    pinned = apply_scheduling(fifo_priority=None, cpu=cfg.cpu)  # first: the warm-up's pages on this core
    if cfg.nice:
        raise_priority(cfg.nice)
    ring: TelemetryRing | None = None
    engine: Engine | None = None
    try:
        if cfg.warm_up_cycles:
            _warm_up(warm_up or setup, cfg)
        engine = setup()
        engine.start()
        ring = TelemetryRing(TELEMETRY.width, cfg.ring_capacity, tag=int(TELEMETRY.signature[:8], 16))
        # real time only now: the warm-up and the set-up (seconds of compiling on a fresh
        # clone) must not hold a core against everything else; everything is allocated
        # (a loop that never sleeps — headless lock-step, or spinning the whole period — stays
        # under the default scheduler: at real-time priority it would hold its core, and the
        # kernel's RT throttling would stop it for 50 ms of every second)
        realtime = cfg.mode == "realtime"
        sleeps = realtime and cfg.spin_s < 1.0 / cfg.rate_hz
        sched = apply_scheduling(fifo_priority=cfg.rt_priority if sleeps else None, lock_memory=cfg.lock_memory and realtime)
        spins = realtime and not sleeps and cfg.rt_priority is not None
        notes = ("SCHED_FIFO not used: the loop spins the whole period",) if spins else ()
        sched = replace(sched, warnings=pinned.warnings + notes + sched.warnings)
        for text in sched.warnings:
            engine.pipeline.warning("scheduling", text)
        w = _Worker(engine, conn, ring, cfg, hb_conn, sched, received, relayed)
        asyncio.run(w.run())
        w._send("stats", 0, w.stats.summary())
        w._flush_events()
        w._send("stopped", 0, w.stats.summary())
    except BaseException:  # the parent must learn why; the devices must end safe
        try:
            conn.send(("fatal", 0, traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass
    finally:
        if engine is not None:
            engine.shutdown()
        if ring is not None:
            ring.close()  # the worker owns and unlinks the segment
        conn.close()


def _heartbeat_relay(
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
                to_worker.send(("heartbeat", 0, None))
            except (BrokenPipeError, OSError):
                return  # the worker is gone
        time.sleep(interval_s)


def _warm_up(setup: Callable[[], Engine], cfg: WorkerConfig) -> None:
    """Run a throwaway engine (its own devices, armed and running) lock-step so that every numba
    kernel is compiled or loaded from the cache before the first deadline: a first call in the
    loop would otherwise stall it for seconds (and leave commands, even an e-stop, unanswered)."""
    warm = setup()
    warm.start()
    try:
        for k in range(cfg.warm_up_cycles):
            if k in (2, 3):
                try:
                    warm.pipeline.command("arm" if k == 2 else "start", cause="warm-up")
                except TaweError:
                    pass  # controller "off": estimation only
            warm.step(1.0 / cfg.rate_hz)
    finally:
        warm.shutdown()


# --------------------------------------------------------------------------- parent handle


def _module_of(fn: Callable[..., object] | None) -> str | None:
    while isinstance(fn, functools.partial):
        fn = fn.func
    return getattr(fn, "__module__", None)


class EngineWorker:
    """Parent-side handle of one worker process (see the module docstring)."""

    def __init__(
        self, setup: Callable[[], Engine], config: WorkerConfig | None = None, *, warm_up: Callable[[], Engine] | None = None
    ) -> None:
        """``warm_up`` builds the throwaway engine of the warm-up (default: ``setup``); on real
        hardware it must be a simulated engine — the warm-up arms and runs it."""
        self.setup = setup
        self.warm_up = warm_up
        self.config = config or WorkerConfig()
        self.process: mp.process.BaseProcess | None = None
        self.ring: TelemetryRing | None = None
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._replies: dict[int, tuple[bool, Any]] = {}
        self._cond = threading.Condition()
        self._events: list[dict[str, Any]] = []
        self._stats: dict[str, Any] = {}
        self.fatal: str | None = None
        self.stopped = threading.Event()  # the worker is gone (ended, crashed or killed)
        self.finished_cleanly = False  # it said it ended (shutdown or max_cycles), devices safe
        self._ready = threading.Event()
        self._threads: list[threading.Thread] = []
        self._closing = False
        self.relay: mp.process.BaseProcess | None = None
        self._ping: Connection | None = None
        self.scheduling: dict[str, Any] | None = None  # the worker's, once ready (Scheduling.as_dict)

    # lifecycle
    def start(self, timeout_s: float = 120.0) -> None:
        # forked from the process server, which has the engine and the setup's module loaded
        # (tawe_engine.runtime.processes); one BLAS thread also where it falls back to spawn
        with one_thread_numerics():
            ctx = process_context(*(m for m in (_module_of(self.setup), _module_of(self.warm_up)) if m))
            parent, child = ctx.Pipe(duplex=True)
            hb_recv, hb_send = ctx.Pipe(duplex=False)  # relay -> worker
            ping_recv, ping_send = ctx.Pipe(duplex=False)  # this process -> relay
            self.process = ctx.Process(
                target=_worker_main,
                args=(self.setup, child, self.config, hb_recv, self.warm_up),
                daemon=True,
                name="tawe-engine",
            )
            self.process.start()
            cfg = self.config
            self.relay = ctx.Process(
                target=_heartbeat_relay,
                args=(
                    hb_send,
                    ping_recv,
                    cfg.heartbeat_interval_s,
                    cfg.hang_timeout_s,
                    None if cfg.rt_priority is None else cfg.rt_priority - RELAY_PRIORITY_BELOW_WORKER,
                ),
                daemon=True,
                name="tawe-heartbeat",
            )
            self.relay.start()
        child.close()
        hb_recv.close()
        hb_send.close()
        ping_recv.close()
        self._ping = ping_send
        self._conn = parent
        rx = threading.Thread(target=self._receive, name="tawe-engine-rx", daemon=True)
        hb = threading.Thread(target=self._heartbeat, name="tawe-engine-hb", daemon=True)
        self._threads = [rx, hb]
        rx.start()
        if not self._ready.wait(timeout_s):
            self.kill()
            raise WorkerError(
                f"the engine worker did not start within {timeout_s} s" + (f":\n{self.fatal}" if self.fatal else "")
            )
        if self.fatal:
            raise WorkerError(f"the engine worker failed to start:\n{self.fatal}")
        hb.start()

    def stop(self, timeout_s: float = 10.0, *, close_ring: bool = True) -> dict[str, Any]:
        """Ask the worker to finish (torque off, devices closed) and wait for it. With
        ``close_ring=False`` the telemetry ring stays readable (drain it, then :meth:`close_ring`)."""
        if self.process is None:
            return {}
        if self.process.is_alive() and not self.stopped.is_set():
            try:
                self._request("shutdown", None, timeout_s)
            except WorkerError:
                pass
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.kill()
        self._closing = True
        self._stop_relay()
        if close_ring:
            self._close_ring()
        return dict(self._stats)

    def close_ring(self) -> None:
        self._close_ring()

    def kill(self, *, close_ring: bool = True) -> None:
        if self.process is not None and self.process.is_alive():
            self.process.kill()
            self.process.join(5.0)
        self._closing = True
        self._stop_relay()
        if close_ring:
            self._close_ring()

    def _close_ring(self) -> None:
        if self.ring is not None:
            self.ring.close()
            self.ring = None

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive() and self.fatal is None

    # requests
    def command(self, name: str, *, by: str = "operator", timeout_s: float = 5.0) -> dict[str, Any]:
        """arm | disarm | start | stop | clear_estop -> {"state", "cycle"}: the engine state after
        it, and the index of the cycle that acts on it; raises WorkerError with the engine's
        reason when refused."""
        return dict(self._request("command", {"name": name, "by": by}, timeout_s))

    def estop(self, reason: str = "operator", timeout_s: float = 5.0) -> dict[str, Any]:
        """-> {"state", "cycle", "safe_epoch"}: answered after the cycle that switched torque off;
        ``safe_epoch`` is that instant (``time.time()`` in the worker)."""
        return self.wait_reply(self.send_estop(reason), timeout_s)

    def send_estop(self, reason: str = "operator") -> int:
        """Send an e-stop without waiting (no lock but the pipe's): its message id for
        :meth:`wait_reply`. The engine trips on the first cycle that reads it."""
        return self._post("command", {"name": "estop", "reason": reason})

    def wait_reply(self, mid: int, timeout_s: float = 5.0) -> dict[str, Any]:
        return dict(self._wait(mid, "command", timeout_s))

    def update_parameters(self, changes: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        return dict(self._request("parameters", changes, timeout_s))

    def marker(self, label: str, timeout_s: float = 5.0) -> dict[str, Any]:
        return dict(self._request("marker", label, timeout_s))

    def stats(self, timeout_s: float = 5.0) -> dict[str, Any]:
        return dict(self._request("stats", None, timeout_s))

    def wait_until_healthy(self, timeout_s: float = 5.0) -> None:
        """Wait until no safety check fails (arming is refused while one does)."""
        deadline = time.monotonic() + timeout_s
        last: object = "no answer"
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WorkerError(f"the engine stayed unhealthy for {timeout_s} s: {last}")
            try:
                st = self.stats(timeout_s=max(0.1, left))  # the first cycles may compile kernels
            except WorkerError as err:
                if not self.alive:
                    raise
                last = err
                continue
            if st.get("fault") is None:
                return
            last = st.get("fault")
            time.sleep(0.02)

    def events(self, *, clear: bool = False) -> list[dict[str, Any]]:
        with self._cond:
            out = list(self._events)
            if clear:
                self._events.clear()
        return out

    def _request(self, kind: str, payload: Any, timeout_s: float) -> Any:
        return self._wait(self._post(kind, payload), kind, timeout_s)

    def _post(self, kind: str, payload: Any) -> int:
        if self._conn is None or not self.alive:
            raise WorkerError("the engine worker is not running" + (f": {self.fatal.splitlines()[-1]}" if self.fatal else ""))
        mid = next(self._ids)
        with self._send_lock:
            try:
                self._conn.send((kind, mid, payload))
            except (BrokenPipeError, OSError) as err:
                raise WorkerError(f"the engine worker is gone ({err})") from None
        return mid

    def _wait(self, mid: int, kind: str, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while mid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.stopped.is_set():
                    raise WorkerError(f"no answer from the engine worker to {kind} within {timeout_s} s")
                self._cond.wait(min(left, 0.05))
            ok, value = self._replies.pop(mid)
        if not ok:
            raise WorkerError(str(value))
        return value

    # threads
    def _receive(self) -> None:
        conn = self._conn
        assert conn is not None
        while True:
            try:
                kind, mid, payload, *rest = conn.recv()
            except (EOFError, OSError):
                break
            with self._cond:
                if kind == "ready":
                    self.ring = TelemetryRing(TELEMETRY.width, name=payload["ring"])
                    self.scheduling = dict(payload["scheduling"])
                    self._ready.set()
                elif kind == "reply":
                    self._replies[mid] = (bool(payload), rest[0] if rest else None)
                elif kind == "events":
                    self._events.extend(payload)
                elif kind == "stats":
                    self._stats = payload
                    if mid:
                        self._replies[mid] = (True, payload)
                elif kind == "fatal":
                    self.fatal = str(payload)
                    self._ready.set()
                elif kind == "stopped":
                    self._stats = payload
                    self.finished_cleanly = True
                    self.stopped.set()
                self._cond.notify_all()
        self.stopped.set()
        with self._cond:
            self._cond.notify_all()

    def _heartbeat(self) -> None:
        """Ping the relay (which heartbeats the worker) and, as a second path, the worker itself."""
        conn = self._conn
        assert conn is not None
        ping = self._ping
        while not self.stopped.is_set() and not self._closing:
            try:
                if ping is not None:
                    ping.send(None)
            except (BrokenPipeError, OSError):
                pass
            with self._send_lock:
                try:
                    conn.send(("heartbeat", 0, None))
                except (BrokenPipeError, OSError):
                    return
            time.sleep(self.config.heartbeat_interval_s)

    def suspend_heartbeat(self) -> None:
        """Stop every heartbeat at once (fault injection: the worker's watchdog must trip)."""
        self._closing = True
        try:
            if self._ping is not None:
                self._ping.send("silence")
        except (BrokenPipeError, OSError):
            pass

    def _stop_relay(self) -> None:
        relay = getattr(self, "relay", None)
        if relay is not None and relay.is_alive():
            relay.terminate()
            relay.join(2.0)
