"""The protocol executor (issue #22): a study's protocol is data (db.models.ProtocolCreate); one
executor in the service runs it, keeps its state in the database and outlives any browser. The
dashboard, LabClient and `tawe experiment protocol-blocks` only create, start, watch and command.

Lifecycle (an explicit state machine, :data:`PROTOCOL_TRANSITIONS`; states in
db.models.ProtocolState)::

    created --start--> running --(a block with a prompt)--> awaiting_operator --resume--> running
    running | awaiting_operator --pause--> paused --resume--> running
    running --(the last block ended)--> complete
    any but complete --abort, an E-STOP or a trip in a block--> aborted
    running | paused | awaiting_operator --(the service restarted)--> interrupted --resume--> running

A block is one run (server.run_factory.new_run, linked by ``Run.protocol_id``): an ``off`` block
is recorded unarmed for its duration, the others are armed and started and end by their
duration. Between blocks the executor counts ``rest_s`` down; a block with a ``prompt`` first
waits for the operator (awaiting_operator; ``resume`` answers it). ``pause`` during a block stops
its run (kept, state stopped) and the block is run again on ``resume``. A block whose run ends
aborted or failed (an E-STOP, a safety trip, a dead worker) aborts the protocol: the E-STOP stays
latched and a protocol never clears it; ``resume`` of an interrupted protocol is refused while
the latch is set. After a restart the interrupted protocol resumes with its first block that has
no complete recording (the one cut short is run again; its failed run stays on record).

Every block's metrics come from :func:`tawe_lab.protocols.block_metrics` and the summary from
:func:`tawe_lab.protocols.reduction_by_condition` (against the off blocks).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from fastapi import HTTPException
from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import (
    Protocol,
    ProtocolCreate,
    ProtocolState,
    Run,
    RunCreate,
    RunState,
    utcnow,
)
from db.models import Session as LabSession
from server.checklist import arm_refusal
from server.errors import invalid
from server.run_factory import new_run
from server.run_metrics import run_metrics
from server.subject_data import consent_refusal
from server.supervisor import RunSupervisor, SupervisorError
from tawe_lab.example_scenarios import load_example
from tawe_lab.protocols import balanced_order, block_scenario, reduction_by_condition
from tawe_lab.scenario import ScenarioError, parse_scenario

__all__ = ["PROTOCOL_TRANSITIONS", "ProtocolError", "ProtocolExecutor"]


def _has_active(p: Protocol) -> bool:
    """The protocol has a block with the active term on (it needs the actuator check passed)."""
    return any(str(b["condition"]) == "active" for b in p.blocks)


log = logging.getLogger(__name__)
S = ProtocolState
PROTOCOL_TRANSITIONS: dict[str, dict[ProtocolState, ProtocolState]] = {
    "start": {S.CREATED: S.RUNNING},
    "prompt": {S.RUNNING: S.AWAITING_OPERATOR},
    "pause": {S.RUNNING: S.PAUSED, S.AWAITING_OPERATOR: S.PAUSED},
    "resume": {S.PAUSED: S.RUNNING, S.AWAITING_OPERATOR: S.RUNNING, S.INTERRUPTED: S.RUNNING},
    "complete": {S.RUNNING: S.COMPLETE},
    "abort": {s: S.ABORTED for s in (S.CREATED, S.RUNNING, S.PAUSED, S.AWAITING_OPERATOR, S.INTERRUPTED)},
    "interrupt": {s: S.INTERRUPTED for s in (S.RUNNING, S.PAUSED, S.AWAITING_OPERATOR)},
}
POLL_S = 0.1  # how often a waiting executor looks at its run and its commands


class ProtocolError(Exception):
    """A command the protocol's state does not allow (a 409 with this message)."""


@dataclass
class _Live:
    """The executor thread of the one protocol that is running (or paused, or waiting)."""

    protocol_id: int
    wake: threading.Event = field(default_factory=threading.Event)
    pause: bool = False
    abort: str | None = None  # the reason, once asked
    run_id: int | None = None
    rest_until_epoch: float | None = None
    prompt: str | None = None
    thread: threading.Thread | None = None


class ProtocolExecutor:
    """Runs at most one protocol at a time (one engine). Thread-safe; the router calls it."""

    def __init__(self, db: Engine, supervisor: RunSupervisor, *, mode: str) -> None:
        self.db, self.sup, self.mode = db, supervisor, mode
        self._lock = threading.RLock()
        self.live: _Live | None = None
        self.reconciled = self._reconcile()

    # ------------------------------------------------------------------ restart
    def _reconcile(self) -> list[int]:
        """At start no protocol is ours: one the database holds as running, paused or waiting was
        left by a service that died. It becomes interrupted (its block's run was failed by the
        supervisor's own reconciliation); an operator resumes it."""
        out = []
        with Session(self.db) as s:
            q = select(Protocol).where(col(Protocol.state).in_([S.RUNNING.value, S.PAUSED.value, S.AWAITING_OPERATOR.value]))
            for p in s.exec(q).all():
                assert p.id is not None
                _move(p, "interrupt")
                p.reason = f"the service restarted during block {p.next_block + 1}"
                blocks = [dict(b) for b in p.blocks]
                if p.next_block < len(blocks) and blocks[p.next_block]["state"] == "running":
                    blocks[p.next_block]["state"] = "failed"
                p.blocks = blocks
                s.add(p)
                out.append(p.id)
            s.commit()
        for pid in out:
            log.warning("protocol %d was live when the service stopped: now interrupted", pid)
        return out

    # ------------------------------------------------------------------ create
    def create(self, body: ProtocolCreate, *, by: str) -> Protocol:
        """The plan checked (its session, its scenario, every block's scenario) and its order
        drawn; state created. Refusals are 422s naming the field."""
        with Session(self.db) as s:
            if s.get(LabSession, body.session_id) is None:
                raise invalid("session_id", f"no session {body.session_id}")
        if body.scenario is not None:
            base = body.scenario
        else:
            try:
                base = load_example(body.example)
            except (KeyError, FileNotFoundError, ValueError):
                raise invalid("example", f"no example scenario {body.example!r} (GET /scenarios/examples)") from None
        conditions: list[str] = [b.condition for b in body.blocks]
        for i, b in enumerate(body.blocks):
            try:
                parse_scenario(block_scenario(b.condition, b.duration_s, base=base), "scenario")
            except ScenarioError as err:
                loc, msg = err.problems[0]
                raise invalid(f"scenario.{'.'.join(map(str, loc))}", f"block {i + 1}: {msg}") from None
        seed = body.randomize.seed if body.randomize is not None else None
        order = balanced_order(conditions, seed) if seed is not None else list(range(len(conditions)))
        blocks: list[dict[str, Any]] = [
            {
                "index": k,
                "planned": i,
                "condition": body.blocks[i].condition,
                "duration_s": body.blocks[i].duration_s,
                "parameter_set_id": body.blocks[i].parameter_set_id,
                "prompt": body.blocks[i].prompt,
                "run_id": None,
                "runs": [],
                "state": "pending",
                "metrics": None,
            }
            for k, i in enumerate(order)
        ]
        p = Protocol(
            session_id=body.session_id,
            plan={**body.model_dump(mode="json"), "base_scenario": base},
            blocks=blocks,
            seed=seed,
            blind=body.blind,
            created_by=by,
        )
        with Session(self.db) as s:
            s.add(p)
            s.commit()
            s.refresh(p)
        return p

    # ------------------------------------------------------------------ commands
    def command(self, protocol_id: int, name: str, *, by: str) -> Protocol:
        """start | pause | resume | abort (PROTOCOL_TRANSITIONS); ProtocolError when refused."""
        with self._lock:
            p = self._load(protocol_id)
            state = ProtocolState(p.state)
            if state not in PROTOCOL_TRANSITIONS[name]:
                raise ProtocolError(f"protocol {protocol_id} is {state.value}: it cannot {name}")
            live = self.live if self.live is not None and self.live.protocol_id == protocol_id else None
            if name in ("start", "resume") and live is None:
                self._forget_ended()
                if self.live is not None:
                    raise ProtocolError(f"protocol {self.live.protocol_id} is running: one protocol at a time (one engine)")
                if self.sup.latched is not None:
                    raise ProtocolError(
                        f"the E-STOP is latched by run {self.sup.latched['run_id']} ({self.sup.latched['reason']}):"
                        " an admin must clear it first"
                    )
                with Session(self.db) as s:  # its blocks would each be refused: say so before the first
                    ses = s.get(LabSession, p.session_id)
                    active = {"controller": {"kind": "iorac", "active": True}} if _has_active(p) else None
                    refusal = None if ses is None else consent_refusal(s, ses.subject_id) or arm_refusal(s, p.session_id, active)
                if refusal is not None:
                    raise ProtocolError(refusal)
                self._save(protocol_id, lambda q: _start(q, name))
                self.live = _Live(protocol_id)
                self.live.thread = threading.Thread(target=self._run, args=(self.live, by), name=f"tawe-protocol-{protocol_id}")
                self.live.thread.start()
            elif name == "resume":
                assert live is not None
                self._save(protocol_id, lambda q: _move(q, "resume"))
                live.pause, live.prompt = False, None
                live.wake.set()
            elif name == "pause":
                assert live is not None
                self._save(protocol_id, lambda q: _move(q, "pause"))
                live.pause = True
                live.wake.set()
            elif name == "abort":
                if live is None:
                    self._save(protocol_id, lambda q: _end(q, "abort", f"aborted by {by}"))
                else:
                    live.abort = f"aborted by {by}"
                    live.wake.set()
            return self._load(protocol_id)

    def _forget_ended(self) -> None:
        """The live protocol's thread ends just after the protocol does (it has nothing left to
        do once the database says ended): it is not live any more."""
        live = self.live
        if live is not None and ProtocolState(self._load(live.protocol_id).state).ended:
            self.live = None

    def unblind(self, protocol_id: int, *, by: str) -> Protocol:
        def do(p: Protocol) -> None:
            if p.unblinded_by is None:
                p.unblinded_by, p.unblinded_at = by, utcnow()

        self._save(protocol_id, do)
        return self._load(protocol_id)

    def status(self, protocol_id: int) -> tuple[Protocol, str | None, float | None]:
        """The protocol, the operator's prompt now and the rest's end (epoch s) when running."""
        p = self._load(protocol_id)
        live = self.live
        if live is not None and live.protocol_id == protocol_id:
            return p, live.prompt, live.rest_until_epoch
        return p, None, None

    def shutdown(self) -> None:
        """The service stops: the executor's thread ends (the supervisor stops the run); the
        protocol is left running in the database, so the next start finds it interrupted."""
        live = self.live
        if live is not None and live.thread is not None:
            live.abort = ""  # "" = stop the thread, not the protocol
            live.wake.set()
            live.thread.join(30.0)

    # ------------------------------------------------------------------ the executor's thread
    def _run(self, live: _Live, by: str) -> None:
        pid = live.protocol_id
        try:
            self._blocks(live, by)
        except Exception as err:  # the protocol must end with a reason, whatever broke
            log.exception("protocol %d failed", pid)
            self._stop_run(live, "protocol error")
            why = f"the executor failed: {type(err).__name__}: {err}"
            self._save(pid, lambda p: _end(p, "abort", why))
        finally:
            if self.live is live:  # (not under the lock: a command may hold it, waiting on the database)
                self.live = None

    def _blocks(self, live: _Live, by: str) -> None:
        pid = live.protocol_id
        first = True
        while True:
            p = self._load(pid)
            if ProtocolState(p.state).ended:  # a block ended it (an E-STOP, a trip, a run that could not start)
                return
            if live.abort is not None:
                if live.abort:
                    self._save(pid, lambda q: _end(q, "abort", live.abort or ""))
                return
            if live.pause:  # the command moved it to paused; resume clears the flag
                self._wait(live, lambda: not live.pause)
                continue
            i = p.next_block
            if i >= len(p.blocks):
                self._save(pid, lambda q: _end(q, "complete", ""))
                return
            block = p.blocks[i]
            asks = [("prompted", block.get("prompt"))]
            if i == 0:
                asks.insert(0, ("start_prompted", p.plan.get("start_prompt")))
            pending = [(flag, text) for flag, text in asks if text and not block.get(flag)]
            if pending:
                flag, text = pending[0]
                with self._lock:  # not while a pause is being recorded
                    if live.pause or live.abort is not None:
                        continue
                    live.prompt = str(text)
                    self._save(pid, lambda q: _move(q, "prompt"))
                self._wait(live, lambda: live.prompt is None or live.pause)
                if live.abort is None and not live.pause:
                    answered = {flag: True}
                    self._save(pid, lambda q: _set_block(q, i, **answered))  # noqa: B023 (used at once)
                continue
            rest = float(p.plan.get("rest_s", 0.0))
            if not first and rest > 0:
                live.rest_until_epoch = time.time() + rest
                self._wait(live, lambda: live.pause or time.time() >= (live.rest_until_epoch or 0.0))
                live.rest_until_epoch = None
                if live.abort is not None or live.pause:
                    continue
            first = False
            self._block(live, p, i, by)

    def _block(self, live: _Live, p: Protocol, i: int, by: str) -> None:
        """Run block ``i``: its run made, recorded, ended; its metrics; the protocol moved on (or
        aborted when the run was)."""
        pid = live.protocol_id
        assert p.id is not None
        block = p.blocks[i]
        cond = str(block["condition"])
        safety_id = p.plan.get("safety_limits_id")
        sc = block_scenario(cond, float(block["duration_s"]), base=p.plan.get("base_scenario"))
        body = RunCreate(
            session_id=p.session_id, scenario=sc, parameter_set_id=block.get("parameter_set_id"), safety_limits_id=safety_id
        )
        if cond != "off":  # armed: the checklist (and for an active block the actuator check) must still hold
            with Session(self.db) as s:
                refusal = arm_refusal(s, p.session_id, sc)
            if refusal is not None:
                why_not = f"block {i + 1} could not start: {refusal}"
                self._save(pid, lambda q: _end(q, "abort", why_not))
                return
        try:
            with Session(self.db) as s:
                run = new_run(s, self.sup, body, mode=self.mode, created_by=f"protocol {pid} ({by})", protocol=(pid, i))
                rid = run.id
        except HTTPException as err:
            why = f"block {i + 1} could not start: {err.detail}"
            self._save(pid, lambda q: _end(q, "abort", why))
            return
        assert rid is not None
        live.run_id = rid
        self._save(pid, lambda q: _set_block(q, i, run_id=rid, state="running", add_run=rid))
        try:
            self.sup.marker(rid, f"protocol {pid} block {i + 1}" + ("" if p.blind else f": {cond}"))
            if cond != "off":
                self.sup.command(rid, "arm", by=f"protocol {pid}")
                self.sup.command(rid, "start", by=f"protocol {pid}")
        except SupervisorError:
            pass  # the run ended already (a trip while arming): its state below says how
        end_at = time.monotonic() + float(block["duration_s"])
        stopped_for: str | None = None  # "time" (an off block's end), "pause" or "abort"
        while not self._run_state(rid).final:
            if stopped_for is None and (live.abort is not None or live.pause):
                stopped_for = "abort" if live.abort is not None else "pause"
                self._stop_run(live, f"protocol {pid}: {stopped_for}")
            elif stopped_for is None and cond == "off" and time.monotonic() >= end_at:
                stopped_for = "time"
                self._stop_run(live, f"protocol {pid}: end of block")
            live.wake.wait(POLL_S)
            live.wake.clear()
        self.sup.wait_settled(rid, 15.0)
        run_row = self._run_row(rid)
        live.run_id = None
        final = RunState(run_row.state)
        if final in (RunState.ABORTED, RunState.FAILED):
            why = f"block {i + 1}: run {rid} {final.value} ({run_row.reason})"

            def aborted(q: Protocol) -> None:
                _set_block(q, i, state=final.value)
                _end(q, "abort", why)

            self._save(pid, aborted)
            return
        if stopped_for in ("pause", "abort"):
            # cut short by the operator: the block is run again on resume (its run stays on record)
            self._save(pid, lambda q: _set_block(q, i, state="repeat", run_id=None))
            return
        metrics = self._metrics(rid)
        self._save(pid, lambda q: _finish_block(q, i, final.value, metrics))

    def _wait(self, live: _Live, done: Any) -> None:
        """Until ``done()`` or an abort (polled, and woken by every command)."""
        while not done() and live.abort is None:
            live.wake.wait(POLL_S)
            live.wake.clear()

    def _stop_run(self, live: _Live, why: str) -> None:
        rid = live.run_id
        if rid is None:
            return
        try:
            self.sup.command(rid, "stop", by=why)
        except SupervisorError:
            pass  # ended already

    # ------------------------------------------------------------------ database
    def _load(self, protocol_id: int) -> Protocol:
        with Session(self.db) as s:
            p = s.get(Protocol, protocol_id)
            if p is None:
                raise LookupError(f"no protocol {protocol_id}")
            s.expunge(p)
            return p

    def _save(self, protocol_id: int, change: Any) -> None:
        with self._lock, Session(self.db) as s:
            p = s.get(Protocol, protocol_id)
            if p is None:
                raise LookupError(f"no protocol {protocol_id}")
            p.blocks = [dict(b) for b in p.blocks]  # a new list: JSON columns see the change
            change(p)
            p.summary = _summary(p)
            s.add(p)
            s.commit()

    def _run_state(self, run_id: int) -> RunState:
        return RunState(self._run_row(run_id).state)

    def _run_row(self, run_id: int) -> Run:
        with Session(self.db) as s:
            r = s.get(Run, run_id)
            assert r is not None
            s.expunge(r)
            return r

    def _metrics(self, run_id: int) -> dict[str, Any]:
        """The block's metrics from its stored rows (server.run_metrics)."""
        return run_metrics(self.db, run_id)


def _move(p: Protocol, name: str) -> None:
    state = ProtocolState(p.state)
    nxt = PROTOCOL_TRANSITIONS[name].get(state)
    if nxt is None:
        raise ProtocolError(f"protocol {p.id} is {state.value}: it cannot {name}")
    p.state = nxt


def _start(p: Protocol, name: str) -> None:
    _move(p, name)
    p.started_at = p.started_at or utcnow()
    p.reason = ""


def _end(p: Protocol, name: str, reason: str) -> None:
    if ProtocolState(p.state).ended:
        return
    _move(p, name)
    p.reason = reason
    p.ended_at = utcnow()


def _set_block(p: Protocol, i: int, *, add_run: int | None = None, **values: Any) -> None:
    b = dict(p.blocks[i])
    b.update(values)
    if add_run is not None:
        b["runs"] = [*b.get("runs", []), add_run]
    p.blocks[i] = b


def _finish_block(p: Protocol, i: int, state: str, metrics: dict[str, Any]) -> None:
    _set_block(p, i, state=state, metrics=metrics)
    p.next_block = i + 1


def _summary(p: Protocol) -> dict[str, Any]:
    done = [b for b in p.blocks if b.get("metrics")]
    return {
        "reduction_by_condition": reduction_by_condition(done),
        "blocks_complete": len(done),
        "order": [b["condition"] for b in p.blocks],
    }
