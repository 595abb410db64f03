"""The run supervisor: one active run per engine, its worker process, and the persistence of
everything the engine records (DESIGN.md §7).

Run lifecycle (an explicit state machine, :data:`RUN_TRANSITIONS`; states in db.models.RunState)::

    created --arm--> armed --start--> running --stop--> stopping --settle--> stopped
    running --(duration reached)--> completing --settle--> completed
    created | armed | running --estop / an engine safety trip--> aborting --settle--> aborted
    any live or ending state --(worker crash, writer error)--> failing --settle--> failed

``settle`` fires once the run's rows and events are stored and its worker has stopped; only then
is the state final (``wait_settled``).

This module is the lifecycle. A thread per active run drains the worker's stream every 0.2 s
through the run's recorder (server.recorder: rows into SampleChunks, events) and hands the rows
to its live view (server.live_view: the console's band power, the 3D view's row), and watches
for trips (the worker's ``Tripped`` message names the cause), completion and a dead worker. A
worker that dies marks the run failed with the reason; the samples up to the last flushed chunk
stay.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlmodel import Session, col, func, or_, select

from db.models import Event, Run, RunState, utcnow
from server.live_view import LIVE_BAND_S, LiveView
from server.recorder import RunRecorder
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig, WorkerError
from tawe_engine.states import EngineState, StateMachine
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.sim import engine_for_scenario

__all__ = ["LIVE_BAND_S", "RUN_TRANSITIONS", "RunState", "RunSupervisor", "SupervisorError"]  # RunState: db.models


SETTLE_TIMEOUT_S = 15.0  # how long a new run or a shutdown waits for an ending run to be stored


_LIVE = (RunState.CREATED, RunState.ARMED, RunState.RUNNING)
_ENDING = (RunState.STOPPING, RunState.COMPLETING, RunState.ABORTING, RunState.FAILING)
RUN_TRANSITIONS: dict[str, dict[RunState, RunState]] = {
    "arm": {RunState.CREATED: RunState.ARMED},
    "start": {RunState.ARMED: RunState.RUNNING},
    "stop": {s: RunState.STOPPING for s in _LIVE},
    "complete": {RunState.RUNNING: RunState.COMPLETING},
    "abort": {s: RunState.ABORTING for s in _LIVE},
    "fail": {s: RunState.FAILING for s in (*_LIVE, *_ENDING)},
    # everything the run recorded is stored (or failed to be) and its worker has stopped
    "settle": {
        RunState.STOPPING: RunState.STOPPED,
        RunState.COMPLETING: RunState.COMPLETED,
        RunState.ABORTING: RunState.ABORTED,
        RunState.FAILING: RunState.FAILED,
    },
}


log = logging.getLogger(__name__)


class SupervisorError(RuntimeError):
    """A request the supervisor refuses (with the reason), mapped to HTTP 409 by the routers."""


def default_worker_factory(scenario: dict[str, Any]) -> EngineWorker:
    return EngineWorker(functools.partial(engine_for_scenario, scenario), WorkerConfig())


class _Active:
    """The active run: its lifecycle, its worker, its recorder and its live view."""

    def __init__(
        self, run_id: int, worker: EngineWorker, recorder: RunRecorder, duration_s: float | None, rate_hz: float = 250.0
    ) -> None:
        self.run_id = run_id
        self.rate_hz = rate_hz  # the engine's cycle rate ([run] control_rate_hz)
        self.worker = worker
        self.sm: StateMachine[RunState] = StateMachine(RunState.CREATED, RUN_TRANSITIONS, "run")
        self.duration_s = duration_s
        self.started_mono: float | None = None
        self.stop_flag = threading.Event()
        # set once the run's end is persisted and its worker stopped: the state machine turns
        # final first (so nothing re-enters), the drain, the worker's stop and the write follow
        self.settled = threading.Event()
        self.safe_epoch: float | None = None  # the wall-clock instant an e-stop found the engine safe
        self.thread: threading.Thread | None = None
        self.lock = threading.RLock()  # lifecycle changes
        self.scenario: dict[str, Any] = {}
        self.simulated = True
        self.recorder = recorder  # the worker's rows and events into the database
        self.live = LiveView(rate_hz)  # the console's band power and the 3D view's row

    @property
    def latest(self) -> np.ndarray:
        """The newest row the recorder has read (NaN before the first)."""
        return self.recorder.latest

    @property
    def samples_dropped(self) -> int:
        return self.recorder.samples_dropped


class RunSupervisor:
    """Owns at most one engine worker. Thread-safe; the routers call it from worker threads."""

    def __init__(
        self,
        db: Engine,
        worker_factory: Callable[[dict[str, Any]], EngineWorker] = default_worker_factory,
        on_engine: Callable[[int | None, int | None], None] | None = None,
    ) -> None:
        """``on_engine(run_id, pid)``: told which engine worker is live (None, None once none
        is): the E-STOP relay (server.estop_relay) stops that one."""
        self.db = db
        self.worker_factory = worker_factory
        self.on_engine = on_engine
        self.active: _Active | None = None
        self.devices_claimed_by: str | None = None  # another user of the devices (a self-test): no run meanwhile
        self.scheduling: dict[str, Any] | None = None  # the newest worker's (Scheduling.as_dict): /health, run records
        self._lock = threading.RLock()
        self.reconciled = self._reconcile()  # what a crash of the service left live
        self.latched = self._latch_from_db()

    # ------------------------------------------------------------------ restart
    def _reconcile(self) -> list[dict[str, Any]]:
        """At start no engine is ours, so a run the database holds as live was left by a service
        that died (SIGKILL, power): it becomes failed (reason: service restarted). One left armed
        or running had torque on: it also sets the E-STOP latch (a ``latch`` event), so nothing
        moves until an admin has looked. Returns ``[{"run_id", "was"}]``."""
        out: list[dict[str, Any]] = []
        with Session(self.db) as s:
            live = [r.value for r in _LIVE]
            for run in s.exec(select(Run).where(col(Run.state).in_(live)).order_by(col(Run.id))).all():
                assert run.id is not None
                was = RunState(run.state)
                run.state = RunState.FAILED
                run.reason = f"service restarted while the run was {was.value}"
                run.ended_at = run.ended_at or utcnow()
                s.add(run)
                if was in (RunState.ARMED, RunState.RUNNING) and run.mode != "replay":  # a replay moves nothing
                    t = _last_event_t(s, run.id)
                    s.add(Event(run_id=run.id, t_s=t, kind="latch", cause="service restarted", values={"was": was.value}))
                out.append({"run_id": run.id, "was": was.value})
            s.commit()
        for r in out:
            log.warning("run %d was %s when the service stopped: now failed", r["run_id"], r["was"])
        return out

    # ------------------------------------------------------------------ the E-STOP latch
    def _latch_from_db(self) -> dict[str, Any] | None:
        """DESIGN.md §6: after an e-stop or a safety trip nothing moves again until an admin
        clears it. The latch is the newest run that ended aborted, or that a restart found armed
        or running (a ``latch`` event), without a ``clear_estop`` event, so it survives a restart
        of the service."""
        with Session(self.db) as s:
            latching = or_(
                Run.state == RunState.ABORTED.value,
                col(Run.id).in_(select(Event.run_id).where(Event.kind == "latch")),
            )
            run = s.exec(select(Run).where(latching).order_by(col(Run.id).desc())).first()
            if run is None or run.id is None:
                return None
            cleared = s.exec(
                select(Event).where(Event.run_id == run.id, Event.kind == "command", Event.cause == "clear_estop")
            ).first()
            return None if cleared is not None else {"run_id": run.id, "reason": run.reason}

    def clear_estop(self, run_id: int, *, by: str) -> None:
        """Release the latch set by run ``run_id`` (an event in that run records who did it).
        Idempotent when nothing is latched; refused when another run holds the latch."""
        with self._lock:
            if self.latched is None:
                return
            if self.latched["run_id"] != run_id:
                raise SupervisorError(f"the E-STOP is latched by run {self.latched['run_id']}, not run {run_id}")
            with Session(self.db) as s:  # after the run's last event in engine time
                t = _last_event_t(s, run_id)
                s.add(Event(run_id=run_id, t_s=t, kind="command", cause="clear_estop", values={"by": by}))
                s.commit()
            self.latched = None

    def latest_for_view(self) -> tuple[Any, dict[str, Any] | None]:
        """For the 3D view: the newest telemetry row of the live run (from the ring, not the
        writer) and its scenario in simulation; (None, None) when no run is live."""
        act = self.active
        if act is None or act.sm.state.ended:
            return None, None
        row = act.live.view_row(act.worker.ring)
        if row is None:
            return None, None
        return row, act.scenario if act.simulated else None

    # ------------------------------------------------------------------ lifecycle
    def create(self, run_id: int, scenario: dict[str, Any], parameters: dict[str, Any], duration_s: float | None) -> None:
        with self._lock:
            if self.latched is not None:
                raise SupervisorError(
                    f"E-STOP latched by run {self.latched['run_id']} ({self.latched['reason']}): an admin must clear it"
                    f" (POST /runs/{self.latched['run_id']}/clear-estop) before another run"
                )
            if self.devices_claimed_by is not None:
                raise SupervisorError(f"the devices are in use by {self.devices_claimed_by}: wait for it to end")
            prev = self.active
            if prev is not None and not prev.sm.state.ended:
                raise SupervisorError(f"run {prev.run_id} is still active: stop it first (one active run per engine)")
            if prev is not None and not prev.settled.wait(SETTLE_TIMEOUT_S):  # its end is being persisted
                raise SupervisorError(f"run {prev.run_id} is still ending (its worker has not stopped): try again")
            worker = self.worker_factory(scenario)
            try:
                worker.start()
                if parameters:
                    worker.update_parameters(parameters)
                worker.wait_until_healthy(30.0)  # "created" means running and ready to arm
            except WorkerError:
                worker.kill()
                raise
            self.scheduling = getattr(worker, "scheduling", None)
            rate_hz = float(scenario.get("run", {}).get("control_rate_hz", 250.0))
            act = _Active(run_id, worker, RunRecorder(self.db, run_id, worker), duration_s, rate_hz)
            act.scenario = scenario
            act.simulated = self.worker_factory is default_worker_factory
            self.active = act
            pid = getattr(getattr(worker, "process", None), "pid", None)
            if self.on_engine is not None and pid is not None:
                self.on_engine(run_id, pid)
            act.thread = threading.Thread(target=self._writer, args=(act,), name=f"tawe-run-{run_id}", daemon=True)
            act.thread.start()

    def claim_devices(self, what: str) -> None:
        """Hold the devices for ``what`` (a self-test): refused while a run is live; no run is
        created until :meth:`release_devices`."""
        with self._lock:
            if self.devices_claimed_by is not None:
                raise SupervisorError(f"the devices are in use by {self.devices_claimed_by}")
            act = self.active
            if act is not None and not act.sm.state.final:
                raise SupervisorError(f"run {act.run_id} is {act.sm.state.value}: the devices are its own until it has ended")
            self.devices_claimed_by = what

    def release_devices(self) -> None:
        with self._lock:
            self.devices_claimed_by = None

    def send_estop(self, run_id: int, *, by: str = "operator", reason: str = "") -> int | None:
        """The first half of an e-stop, for the fast path: send it to the engine now — no lock,
        no database, no wait — and return the message id for :meth:`estop`; None when ``run_id``
        is not the live run (then :meth:`estop` alone says why)."""
        act = self.active
        if act is None or act.run_id != run_id or act.sm.state.ended:
            return None
        try:
            return act.worker.send_estop(reason or f"operator ({by})")
        except WorkerError:
            return None

    def estop(
        self, run_id: int, *, by: str = "operator", reason: str = "", sent: int | None = None
    ) -> tuple[RunState, float | None]:
        """Torque off, then the run ended aborted and the latch set. ``sent``: the id from
        :meth:`send_estop` when the message has gone already. Returns the run state and the
        wall-clock instant the engine was safe (its own timestamp: the cycle that switched
        torque off; the time the worker was found dead when it was). On a run that has ended
        already (the E-STOP relay's e-stop got there first) nothing changes: its state and the
        instant an e-stop found it safe, if one did."""
        act = self._get(run_id)
        with act.lock:
            if act.sm.state.ended:
                return act.sm.state, act.safe_epoch
            try:
                ack = act.worker.wait_reply(sent) if sent is not None else act.worker.estop(reason or f"operator ({by})")
                act.safe_epoch = float(ack["safe_epoch"])
            except WorkerError:
                act.safe_epoch = time.time()  # a dead worker has no torque either; the run ends aborted regardless
            self._end(act, "abort", f"e-stop by {by}" + (f": {reason}" if reason else ""))
            return act.sm.state, act.safe_epoch

    def safe_epoch(self, run_id: int) -> float | None:
        """When run ``run_id``'s engine was safe: the cycle an e-stop switched torque off, or, for a
        run that ended otherwise (a failure, a stop), when its worker had stopped (None: not yet,
        or another run is active)."""
        act = self.active
        return act.safe_epoch if act is not None and act.run_id == run_id else None

    def command(self, run_id: int, name: str, *, by: str = "operator") -> RunState:
        """arm | start | stop (an e-stop is :meth:`estop`)."""
        act = self._get(run_id)
        with act.lock:
            st = act.sm.state
            if not act.sm.allowed(name):
                raise SupervisorError(str(_refusal(act.sm, name)))
            if name == "stop":
                try:
                    if st is not RunState.CREATED:
                        act.worker.command("stop", by=by)
                except WorkerError:
                    pass
                self._end(act, "stop", f"stopped by {by}")
                return act.sm.state
            try:
                act.worker.command(name, by=by)
            except WorkerError as err:
                raise SupervisorError(str(err)) from None
            act.sm.fire(name)
            if name == "start":
                act.started_mono = time.monotonic()
            self._update_run(run_id, state=act.sm.state.value, started_at=utcnow() if name == "start" else None)
            return act.sm.state

    def marker(self, run_id: int, label: str) -> None:
        act = self._get(run_id)
        try:
            act.worker.marker(label)
        except WorkerError as err:
            raise SupervisorError(str(err)) from None

    def is_live(self, run_id: int) -> bool:
        act = self.active
        return act is not None and act.run_id == run_id and not act.sm.state.ended

    def wait_settled(self, run_id: int, timeout: float) -> bool:
        """Wait until ``run_id`` has ended and everything it recorded is stored (True), or the
        timeout passes (False). A run that is not the active one is settled."""
        act = self.active
        if act is None or act.run_id != run_id:
            return True
        return act.settled.wait(timeout)

    def telemetry_reader(self, run_id: int) -> Any:
        """A new reader on the active run's telemetry ring (None when the run is not live)."""
        act = self.active
        if act is None or act.run_id != run_id or act.sm.state.ended or act.worker.ring is None:
            return None
        return act.worker.ring.reader()

    def shutdown(self) -> None:
        """Stop the active run and return once everything it recorded is stored (an end already
        under way in the writer thread holds the run's lock until it is)."""
        with self._lock:
            act = self.active
            if act is None:
                return
            with act.lock:
                if not act.sm.state.ended:
                    try:
                        act.worker.command("stop", by="service shutdown")
                    except WorkerError:
                        pass
                    self._end(act, "stop", "the service shut down")
            act.settled.wait(SETTLE_TIMEOUT_S)

    # ------------------------------------------------------------------ internals
    def _get(self, run_id: int) -> _Active:
        act = self.active
        if act is None or act.run_id != run_id:
            raise SupervisorError(f"run {run_id} is not the engine's active run")
        return act

    def _end(self, act: _Active, how: str, reason: str) -> None:
        """Move to an ending state, drain and persist everything, stop the worker, settle
        (caller holds act.lock). Fail-safe: an abort latches in memory at once, the worker is
        stopped whatever the database does, and a database that does not answer gets the run's
        end later (:meth:`_persist_when_possible`); nothing here raises for the database."""
        if act.sm.state.ended:
            return
        act.sm.fire(how)
        act.stop_flag.set()
        if how == "abort":  # an e-stop or a safety trip: latched until an admin clears it
            self.latched = {"run_id": act.run_id, "reason": reason}
        stats: dict[str, Any] = {}
        fields: dict[str, Any] = {}
        try:
            if act.thread is not None and act.thread is not threading.current_thread():
                act.thread.join(10.0)
            stored = self._try(lambda: self._drain(act, final=True))
            stats = act.worker.stop(close_ring=False)
            stored = self._try(lambda: self._drain(act, final=True)) and stored
            act.worker.close_ring()
            timing = {**stats, "samples_dropped": act.samples_dropped}
            fields = {"state": _settled_state(act), "reason": reason, "ended_at": utcnow(), "timing": timing}
            if not stored:
                fields["reason"] = f"{reason} (the database failed while the run's last rows were stored)"
            if not self._try(lambda: self._update_run(act.run_id, **fields)):
                self._persist_when_possible(act.run_id, fields)
        finally:  # over, stored or not: the next run may start
            self._settle(act)

    @staticmethod
    def _try(write: Callable[[], None]) -> bool:
        """Run a database write; False (logged) when the database refused it."""
        try:
            write()
            return True
        except SQLAlchemyError:
            log.exception("the database failed while a run ended")
            return False

    def _persist_when_possible(self, run_id: int, fields: dict[str, Any], every_s: float = 1.0, for_s: float = 3600.0) -> None:
        """Write a run's end once the database answers again (a thread, retrying every ``every_s``)."""

        def retry() -> None:
            deadline = time.monotonic() + for_s
            while time.monotonic() < deadline:
                time.sleep(every_s)
                if self._try(lambda: self._update_run(run_id, **fields)):
                    return
            log.error("run %s: its end was never stored (%s)", run_id, fields.get("state"))

        threading.Thread(target=retry, name=f"tawe-persist-{run_id}", daemon=True).start()

    def _settle(self, act: _Active) -> None:
        """The run's end is stored (or failed to be): its final state (the only place the
        lifecycle reaches one), the next run may start, and no E-STOP relay aims at its worker
        any longer."""
        if act.sm.allowed("settle"):
            act.sm.fire("settle")
        if act.safe_epoch is None:  # ended otherwise than by an e-stop: its worker is stopped (or dead) by now
            act.safe_epoch = time.time()
        act.settled.set()
        if self.on_engine is not None and self.active is act:
            self.on_engine(None, None)

    def _writer(self, act: _Active) -> None:
        while not act.stop_flag.wait(0.2):
            try:
                self._drain(act, final=False)
            except Exception as err:  # the writer must not die silently; the run fails visibly
                if not act.lock.acquire(timeout=0.05):
                    return  # a request is ending the run (it stores what it can, fail-safe)
                try:
                    act.stop_flag.set()
                    why = f"writer error: {type(err).__name__}: {err}"
                    if act.sm.state.ended:
                        pass
                    elif act.latest[TELEMETRY.slices["engine_state"]][0] == EngineState.ESTOP.value:
                        self._end(act, "abort", f"safety trip while the {why}")  # it latches, fail-safe
                    else:
                        act.sm.fire("fail")
                        try:
                            act.worker.stop()  # torque off and devices closed: a failed run drives nothing
                            fields = {
                                "state": _settled_state(act),
                                "reason": why,
                                "ended_at": utcnow(),
                                "timing": {"samples_dropped": act.samples_dropped},
                            }
                            if not self._try(functools.partial(self._update_run, act.run_id, **fields)):
                                self._persist_when_possible(act.run_id, fields)
                        finally:
                            self._settle(act)
                finally:
                    act.lock.release()
                return
            self._watch(act)

    def _watch(self, act: _Active) -> None:
        w = act.worker
        if act.sm.state.ended:
            return
        ended_tripped = False
        if not w.alive:
            # the process can be gone before its last messages are read: the receiver sets
            # `stopped` at the pipe's end (prompt once the process has exited), so wait for it
            # before judging how the worker ended — outside the lock an e-stop would need
            if w.process is not None and not w.process.is_alive():
                w.stopped.wait(1.0)
            if w.finished_cleanly:  # its last rows first: an end by a trip (a signal, a fault) is a trip
                self._drain(act, final=False)
            ended_tripped = w.finished_cleanly and act.latest[TELEMETRY.slices["engine_state"]][0] == EngineState.ESTOP.value
        if not w.alive and not ended_tripped:
            if not act.lock.acquire(timeout=0.05):  # a request is ending the run right now
                return
            try:
                if w.finished_cleanly and act.sm.state is RunState.RUNNING:
                    # it ran its WorkerConfig.max_cycles (simulated-clock runs) and ended cleanly
                    self._end(act, "complete", f"the engine ran its {w.config.max_cycles} cycles")
                elif not act.sm.state.ended:
                    reason = "the engine worker died" + (f": {w.fatal.strip().splitlines()[-1]}" if w.fatal else "")
                    act.sm.fire("fail")
                    act.stop_flag.set()
                    try:
                        self._drain(act, final=True)
                        w.kill()
                        timing = {"samples_dropped": act.samples_dropped}
                        self._update_run(act.run_id, state=_settled_state(act), reason=reason, ended_at=utcnow(), timing=timing)
                    finally:
                        self._settle(act)
            finally:
                act.lock.release()
            return
        if act.latest[TELEMETRY.slices["engine_state"]][0] == EngineState.ESTOP.value:
            # the worker reports the trip with its cause on the cycle it happened (right after
            # that cycle's row, which may be read first)
            trip = w.wait_for_trip(1.0)
            cause = trip.cause if trip is not None else "unknown"
            if act.lock.acquire(timeout=0.05):
                try:
                    self._end(act, "abort", f"safety trip: {cause}")
                finally:
                    act.lock.release()
            return
        if act.sm.state is RunState.RUNNING and act.duration_s is not None and act.started_mono is not None:
            if time.monotonic() - act.started_mono >= act.duration_s and act.lock.acquire(timeout=0.05):
                try:
                    if act.sm.state is RunState.RUNNING:
                        try:
                            w.command("stop", by="duration reached")
                        except WorkerError:
                            pass
                        self._end(act, "complete", f"duration {act.duration_s} s reached")
                finally:
                    act.lock.release()

    @staticmethod
    def _drain(act: _Active, *, final: bool) -> None:
        """The recorder stores what is new; the live view gets the rows."""
        act.live.add(act.recorder.drain(final=final))

    def live_tremor(self, run_id: int) -> np.ndarray | None:
        """(8,): the tremor-band power (rad²) of [y wfe, y rud, true wfe, true rud] over the last
        LIVE_BAND_S of the live run, then their 3-12 Hz peak frequencies (Hz) (NaN until that
        much is recorded; the true angles in simulation only)."""
        act = self.active
        if act is None or act.run_id != run_id:
            return None
        return np.concatenate([act.live.band_power, act.live.peak_hz])

    def _update_run(self, run_id: int, **fields: Any) -> None:
        with Session(self.db) as s:
            run = s.get(Run, run_id)
            if run is None:
                return
            for k, v in fields.items():
                if v is not None:
                    setattr(run, k, v)
            s.add(run)
            s.commit()


def _last_event_t(s: Session, run_id: int) -> float:
    """The engine time of the run's last event (0 without one): where an event the service adds goes."""
    return float(s.exec(select(func.max(Event.t_s)).where(Event.run_id == run_id)).one() or 0.0)


def _settled_state(act: _Active) -> str:
    """The final state the ending run settles in (what the database records of it)."""
    return RUN_TRANSITIONS["settle"][act.sm.state].value


def _refusal(sm: StateMachine[RunState], name: str) -> str:
    ok = [e for e, m in sm.table.items() if sm.state in m and e in ("arm", "start", "stop", "abort")]
    return f"cannot {name} a run that is {sm.state.value}; allowed now: {', '.join(ok).replace('abort', 'estop') or 'nothing'}"
