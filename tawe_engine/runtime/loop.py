"""The engine worker's process: the 250 Hz loop on an asyncio loop with absolute deadlines
(DESIGN.md §2, §8; the whole picture in the docstring of tawe_engine.runtime.worker).

Per cycle k with deadline t_k = t_0 + k·T (absolute, so errors do not accumulate): sleep with
asyncio until ``spin_s`` before t_k, spin the rest. The loop is a selector loop on ``select()``
(:func:`precise_event_loop`), whose timeout has microseconds: asyncio's default epoll selector
rounds every timeout up to a whole millisecond, which made its sleeps end 0.5-1 ms late and
the spin twice as long (docs/engine.md);
apply every message that arrived (so an e-stop acts on the next cycle after it arrives, and is
answered once that cycle's step has switched torque off, with its wall-clock instant); run
:meth:`Engine.step` with the measured period, the heartbeat age and the run of missed deadlines;
publish the row; report a trip (:class:`~tawe_engine.runtime.messages.Tripped`) on the cycle it
happened. A cycle that ends after the next deadline is a *miss*; the deadlines it overran are
skipped (counted), never run late in a burst. ``mode="headless"`` runs lock-step without
sleeping (the period passed in is the nominal one).
"""

from __future__ import annotations

import asyncio
import gc
import os
import selectors
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection

from tawe_engine.errors import TaweError
from tawe_engine.runtime.config import ESTOP_SIGNAL, WorkerConfig
from tawe_engine.runtime.engine import Engine
from tawe_engine.runtime.messages import (
    Command,
    Estop,
    Events,
    Fatal,
    FromWorker,
    Heartbeat,
    Marker,
    Parameters,
    Ready,
    Reply,
    Request,
    Shutdown,
    Stats,
    StatsRequest,
    Stopped,
    Tripped,
)
from tawe_engine.runtime.ring import TelemetryRing
from tawe_engine.runtime.scheduling import Scheduling, apply_scheduling, current_scheduling, raise_priority
from tawe_engine.runtime.timing import TimingStats
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY

__all__ = ["WorkerLoop", "warm_up_engine", "worker_main"]


class WorkerLoop:
    """The 250 Hz loop in the worker process (the module docstring of tawe_engine.runtime.worker)."""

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
        self.inbox: deque[Request] = deque()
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
        self.was_tripped = False  # the engine was in ESTOP after the previous cycle

    def _on_readable(self) -> None:
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                self.cycles_since_hb = 0  # any message proves the parent is alive
                if not isinstance(msg, Heartbeat):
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

    def _send(self, msg: FromWorker) -> None:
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
            self._send(Reply(mid, True, {"state": state, "cycle": cycle, "safe_epoch": safe_epoch}))
        self.estop_acks.clear()

    def _apply(self) -> None:
        pl = self.engine.pipeline
        while self.inbox:
            msg = self.inbox.popleft()
            try:
                match msg:
                    case Estop(id=mid, reason=reason):
                        pl.trip("estop", {"reason": reason})
                        self.estop_acks.append((mid, pl.cycle_index))  # answered once this cycle has switched torque off
                        continue
                    case Command(name=name, by=by):
                        pl.command(name, cause=by)
                    case Parameters(changes=changes):
                        pl.update_parameters(changes)
                    case Marker(label=label):
                        pl.marker(label)
                    case StatsRequest(id=mid):
                        self._send(Stats(mid, {**self.stats.summary(), "state": pl.state.name.lower(), "fault": pl.fault}))
                        continue
                    case Shutdown():
                        self.running = False
                self._send(Reply(msg.id, True, {"state": pl.state.name.lower(), "cycle": pl.cycle_index}))
            except TaweError as err:  # refused: the reason goes back, the loop goes on
                self._send(Reply(msg.id, False, error=str(err)))

    def _flush_events(self) -> None:
        ev = self.engine.pipeline.events
        if ev:
            self._send(Events([e.as_dict() for e in ev]))
            ev.clear()

    def _report_trip(self) -> None:
        """Tell the parent the cause of the trip of this cycle (the newest trip event)."""
        pl = self.engine.pipeline
        trip = next((e for e in reversed(pl.events) if e.kind == "trip"), None)
        cause = trip.cause if trip is not None else "unknown"
        reason = str(trip.values.get("reason", "")) if trip is not None and trip.values else ""
        self._send(Tripped(pl.cycle_index - 1, cause, reason, self.safe_since or time.time()))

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
        self._send(Ready(self.ring.name, TELEMETRY.signature, self.scheduling.as_dict()))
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
            tripped = self.engine.pipeline.state is EngineState.ESTOP
            if tripped and not self.was_tripped:
                self._report_trip()
            self.was_tripped = tripped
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
                self._send(Stats(0, self.stats.summary()))
            if cfg.max_cycles is not None and self.stats.n >= cfg.max_cycles:
                self.running = False
            if self.parent_gone:
                gone_at = end if gone_at is None else gone_at
                if not self.engine.pipeline.state.torque_enabled and end - gone_at >= cfg.exit_grace_s:
                    self.running = False
        loop.remove_reader(self.conn.fileno())
        gc.enable()


def worker_main(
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
            warm_up_engine(warm_up or setup, cfg)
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
        w = WorkerLoop(engine, conn, ring, cfg, hb_conn, sched, received, relayed)
        with asyncio.Runner(loop_factory=precise_event_loop) as runner:
            runner.run(w.run())
        w._send(Stats(0, w.stats.summary()))
        w._flush_events()
        w._send(Stopped(w.stats.summary()))
    except BaseException:  # the parent must learn why; the devices must end safe
        try:
            conn.send(Fatal(traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass
    finally:
        if engine is not None:
            engine.shutdown()
        if ring is not None:
            ring.close()  # the worker owns and unlinks the segment
        conn.close()


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """An asyncio loop whose sleeps end when asked: the selector is ``select()`` (a timeout in
    microseconds) instead of epoll (whole milliseconds, rounded up). The worker's loop watches one
    or two descriptors, so select's limits (descriptors below FD_SETSIZE, a scan per call) do not
    matter; under SCHED_FIFO the kernel adds no timer slack."""
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


def warm_up_engine(setup: Callable[[], Engine], cfg: WorkerConfig) -> None:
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
