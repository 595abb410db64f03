"""The engine worker: a process (forked from a preloaded process server) running the 250 Hz cycle on an asyncio loop with
absolute deadlines (DESIGN.md §2, §8). This module is the parent's handle; the process's loop is
:mod:`tawe_engine.runtime.loop`, its heartbeat relay :mod:`tawe_engine.runtime.heartbeat_relay`,
their messages :mod:`tawe_engine.runtime.messages`.

Parent side, :class:`EngineWorker`::

    w = EngineWorker(setup, WorkerConfig(mode="realtime"))   # setup: picklable () -> Engine
    w.start()                      # spawns; returns when the worker's engine is ready
    w.command("arm"); w.command("start"); w.estop("why")
    w.update_parameters({"controller.k_chi": [0.3, 0.3]}); w.marker("block 1")
    reader = w.ring.reader()       # telemetry rows (tawe_engine.telemetry.TELEMETRY layout)
    w.events(), w.stats()          # events so far, timing statistics
    w.stop()

Messages on one duplex pipe, one frozen dataclass each (:mod:`tawe_engine.runtime.messages`).
The handle's view of the worker is a state machine (:data:`HANDLE_TRANSITIONS`)::

    starting --ready--> ready --stop--> stopping --stopped--> stopped   (its devices shut down)
    starting | ready | stopping --fail--> failed   (a Fatal message, or the pipe closed unannounced)
    starting | ready | stopping --kill--> killed
    ready --stopped--> stopped                      (it ended by itself: max_cycles, a signal)

The handle receives on a background thread and, from another, pings a heartbeat *relay* process
and heartbeats the worker every ``heartbeat_interval_s``; the relay (its own process, so the
service's interpreter lock cannot delay it) heartbeats the worker while the parent exists and
has pinged it within ``hang_timeout_s``. Telemetry never goes through the pipe: one fixed-layout
row per cycle into the shared-memory ring (:mod:`tawe_engine.runtime.ring`).

Failing safe: the engine's supervisor trips on heartbeat loss (no message from the parent for
SafetyLimits.heartbeat_timeout_s, counted in executed cycles so that a stall of the whole machine,
which stops this loop as well, does not count as a silent parent) and on repeated misses; the worker also checks that its
parent still exists (a SIGKILLed parent is noticed within one cycle through ``os.getppid``),
then trips, writes a last frame with torque off, shuts the devices down and exits; SIGTERM and
SIGINT do the same (trip with the signal's name, a last frame with torque off, devices shut down,
:class:`~tawe_engine.runtime.messages.Stopped` sent). :data:`ESTOP_SIGNAL` (SIGUSR1, from the
service's E-STOP relay) trips the next cycle as an e-stop message would, and the loop goes on.
Every trip is reported as it happens (:class:`~tawe_engine.runtime.messages.Tripped`,
:attr:`EngineWorker.tripped`). BLAS/OpenMP threads are limited to one in the worker (set in its
environment before numpy loads).
"""

from __future__ import annotations

import functools
import itertools
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from enum import Enum
from multiprocessing.connection import Connection
from typing import Any

from tawe_engine.runtime.config import ESTOP_SIGNAL, RELAY_PRIORITY_BELOW_WORKER, WorkerConfig, WorkerError
from tawe_engine.runtime.engine import Engine
from tawe_engine.runtime.heartbeat_relay import heartbeat_relay
from tawe_engine.runtime.loop import worker_main
from tawe_engine.runtime.messages import (
    Command,
    Estop,
    Events,
    Fatal,
    Heartbeat,
    Marker,
    Parameters,
    Ready,
    Reply,
    Shutdown,
    Stats,
    StatsRequest,
    Stopped,
    ToWorker,
    Tripped,
)
from tawe_engine.runtime.processes import one_thread_numerics, process_context
from tawe_engine.runtime.ring import TelemetryRing
from tawe_engine.runtime.timing import TimingStats, timing_summary
from tawe_engine.states import StateMachine
from tawe_engine.telemetry import TELEMETRY

__all__ = [
    "ESTOP_SIGNAL",
    "HANDLE_TRANSITIONS",
    "RELAY_PRIORITY_BELOW_WORKER",
    "EngineWorker",
    "HandleState",
    "TimingStats",
    "WorkerConfig",
    "WorkerError",
    "timing_summary",
]


class HandleState(Enum):
    STARTING = "starting"
    READY = "ready"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAILED = "failed"
    KILLED = "killed"

    @property
    def final(self) -> bool:
        return self in (HandleState.STOPPED, HandleState.FAILED, HandleState.KILLED)


_RUNNING = (HandleState.STARTING, HandleState.READY, HandleState.STOPPING)
HANDLE_TRANSITIONS: dict[str, dict[HandleState, HandleState]] = {
    "ready": {HandleState.STARTING: HandleState.READY},
    "stop": {HandleState.STARTING: HandleState.STOPPING, HandleState.READY: HandleState.STOPPING},
    "stopped": {HandleState.READY: HandleState.STOPPED, HandleState.STOPPING: HandleState.STOPPED},
    "fail": {s: HandleState.FAILED for s in _RUNNING},
    "kill": {s: HandleState.KILLED for s in _RUNNING},
}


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
        self.sm: StateMachine[HandleState] = StateMachine(HandleState.STARTING, HANDLE_TRANSITIONS, "engine worker")
        self.process: mp.process.BaseProcess | None = None
        self.ring: TelemetryRing | None = None
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._replies: dict[int, Reply | Stats] = {}
        self._cond = threading.Condition()
        self._events: list[dict[str, Any]] = []
        self._stats: dict[str, Any] = {}
        self.fatal: str | None = None  # the worker's traceback, when it failed
        self.tripped: Tripped | None = None  # its first trip (an e-stop or a safety trip), as it reported it
        self.stopped = threading.Event()  # the worker is gone (ended, crashed or killed)
        self._heartbeats_suspended = False
        self._killing = False
        self._threads: list[threading.Thread] = []
        self.relay: mp.process.BaseProcess | None = None
        self._ping: Connection | None = None
        self.scheduling: dict[str, Any] | None = None  # the worker's, once ready (Scheduling.as_dict)

    @property
    def state(self) -> HandleState:
        return self.sm.state

    @property
    def finished_cleanly(self) -> bool:
        """It said it ended (shutdown, max_cycles, a signal): devices safe."""
        return self.sm.state is HandleState.STOPPED

    def _move(self, event: str) -> None:
        """Fire ``event`` when the state allows it (caller holds ``_cond``); a final state stays."""
        if self.sm.allowed(event):
            self.sm.fire(event)
        if self.sm.state.final:
            self.stopped.set()
        self._cond.notify_all()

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
                target=worker_main,
                args=(self.setup, child, self.config, hb_recv, self.warm_up),
                daemon=True,
                name="tawe-engine",
            )
            self.process.start()
            cfg = self.config
            self.relay = ctx.Process(
                target=heartbeat_relay,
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
        with self._cond:
            started = self._cond.wait_for(lambda: self.sm.state is not HandleState.STARTING, timeout_s)
        if not started:
            self.kill()
            raise WorkerError(f"the engine worker did not start within {timeout_s} s")
        if self.fatal:
            raise WorkerError(f"the engine worker failed to start:\n{self.fatal}")
        if self.sm.state is not HandleState.READY:
            raise WorkerError(f"the engine worker ended while starting ({self.sm.state.value})")
        hb.start()

    def stop(self, timeout_s: float = 10.0, *, close_ring: bool = True) -> dict[str, Any]:
        """Ask the worker to finish (torque off, devices closed) and wait for it. With
        ``close_ring=False`` the telemetry ring stays readable (drain it, then :meth:`close_ring`)."""
        if self.process is None:
            return {}
        with self._cond:
            self._move("stop")
        if self.process.is_alive() and not self.stopped.is_set():
            try:
                self._request(Shutdown(next(self._ids)), timeout_s)
            except WorkerError:
                pass
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.kill(close_ring=False)
        else:
            self.stopped.wait(2.0)  # its last messages (Stopped, then the pipe's end) read: a final state
        self._stop_relay()
        if close_ring:
            self._close_ring()
        return dict(self._stats)

    def close_ring(self) -> None:
        self._close_ring()

    def kill(self, *, close_ring: bool = True) -> None:
        if self.process is not None and self.process.is_alive():
            self._killing = True  # the pipe's end that follows is this kill, not a crash
            self.process.kill()
            self.process.join(5.0)
            with self._cond:
                self._move("kill")
            self.stopped.wait(2.0)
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
        return self._request(Command(next(self._ids), name, by), timeout_s)

    def estop(self, reason: str = "operator", timeout_s: float = 5.0) -> dict[str, Any]:
        """-> {"state", "cycle", "safe_epoch"}: answered after the cycle that switched torque off;
        ``safe_epoch`` is that instant (``time.time()`` in the worker; when torque was off
        already, the instant it went off)."""
        return self.wait_reply(self.send_estop(reason), timeout_s)

    def send_estop(self, reason: str = "operator") -> int:
        """Send an e-stop without waiting (no lock but the pipe's): its message id for
        :meth:`wait_reply`. The engine trips on the first cycle that reads it."""
        return self._post(Estop(next(self._ids), reason))

    def wait_reply(self, mid: int, timeout_s: float = 5.0) -> dict[str, Any]:
        return self._wait(mid, "estop", timeout_s)

    def update_parameters(self, changes: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        return self._request(Parameters(next(self._ids), changes), timeout_s)

    def marker(self, label: str, timeout_s: float = 5.0) -> dict[str, Any]:
        return self._request(Marker(next(self._ids), label), timeout_s)

    def stats(self, timeout_s: float = 5.0) -> dict[str, Any]:
        return self._request(StatsRequest(next(self._ids)), timeout_s)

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

    def wait_for_trip(self, timeout_s: float = 1.0) -> Tripped | None:
        """The worker's first trip; it is sent on the cycle it happened, right after that
        cycle's row, so a reader that saw the row waits here at most for the pipe."""
        with self._cond:
            self._cond.wait_for(lambda: self.tripped is not None or self.stopped.is_set(), timeout_s)
            return self.tripped

    def events(self, *, clear: bool = False) -> list[dict[str, Any]]:
        with self._cond:
            out = list(self._events)
            if clear:
                self._events.clear()
        return out

    def _request(self, msg: Command | Parameters | Marker | StatsRequest | Shutdown, timeout_s: float) -> dict[str, Any]:
        what = "stats" if isinstance(msg, StatsRequest) else type(msg).__name__.lower()
        return self._wait(self._post(msg), what, timeout_s)

    def _post(self, msg: ToWorker) -> int:
        if self._conn is None or not self.alive:
            raise WorkerError("the engine worker is not running" + (f": {self.fatal.splitlines()[-1]}" if self.fatal else ""))
        with self._send_lock:
            try:
                self._conn.send(msg)
            except (BrokenPipeError, OSError) as err:
                raise WorkerError(f"the engine worker is gone ({err})") from None
        return getattr(msg, "id", 0)

    def _wait(self, mid: int, what: str, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while mid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.stopped.is_set():
                    raise WorkerError(f"no answer from the engine worker to {what} within {timeout_s} s")
                self._cond.wait(min(left, 0.05))
            answer = self._replies.pop(mid)
        if isinstance(answer, Stats):
            return dict(answer.stats)
        if not answer.ok:
            raise WorkerError(answer.error)
        return dict(answer.value)

    # threads
    def _receive(self) -> None:
        conn = self._conn
        assert conn is not None
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            with self._cond:
                match msg:
                    case Ready(ring=ring, scheduling=scheduling):
                        self.ring = TelemetryRing(TELEMETRY.width, name=ring)
                        self.scheduling = dict(scheduling)
                        self._move("ready")
                    case Reply(id=mid):
                        self._replies[mid] = msg
                    case Events(events=events):
                        self._events.extend(events)
                    case Stats(id=mid, stats=stats):
                        self._stats = stats
                        if mid:
                            self._replies[mid] = msg
                    case Tripped():
                        if self.tripped is None:
                            self.tripped = msg
                    case Fatal(traceback=tb):
                        self.fatal = tb
                        self._move("fail")
                    case Stopped(stats=stats):
                        self._stats = stats
                        self._move("stopped")
                self._cond.notify_all()
        with self._cond:
            # the pipe closed without a Stopped: killed by kill(), else crashed (a final state stays)
            self._move("kill" if self._killing else "fail")  # a final state: `stopped` is set

    def _heartbeat(self) -> None:
        """Ping the relay (which heartbeats the worker) and, as a second path, the worker itself."""
        conn = self._conn
        assert conn is not None
        ping = self._ping
        beat = Heartbeat()
        while not self._heartbeats_suspended and self.sm.state in (HandleState.READY, HandleState.STOPPING):
            try:
                if ping is not None:
                    ping.send(None)
            except (BrokenPipeError, OSError):
                pass
            with self._send_lock:
                try:
                    conn.send(beat)
                except (BrokenPipeError, OSError):
                    return
            time.sleep(self.config.heartbeat_interval_s)

    def suspend_heartbeat(self) -> None:
        """Stop every heartbeat at once (fault injection: the worker's watchdog must trip)."""
        self._heartbeats_suspended = True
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
