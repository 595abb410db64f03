"""Replaying a stored run into a new run linked to it (issue #22; the algorithm is
tawe_lab.replay): ``POST /runs/{id}/replay`` and ``tawe replay`` both come here.

A replay moves nothing (no devices), so it runs whatever the E-STOP latch says and beside a live
run. The service runs it in a process of its own at low priority (niceness 10): the replay is a
busy loop for a while, and the service's interpreter carries the engine's heartbeat and the
E-STOP. The new run (mode "replay", ``replay_of`` the original) is ``running`` while it goes,
then ``completed`` with ``timing`` {``cycles``, ``wall_s``, ``max_abs_diff`` {channel: value},
``equal_within_1e9``, ``live_parameter_changes``}, or ``failed`` with the reason.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

from sqlalchemy.engine import Engine
from sqlmodel import Session, select

from db.engine import make_engine
from db.models import Event, ParameterSet, Run, RunState, json_safe, utcnow
from db.records import layout_mismatch
from db.samples import ChunkWriter
from server.streaming import streamed_chunks
from tawe_engine.runtime.processes import process_context
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.replay import replay

__all__ = ["REPLAY_TOLERANCE", "ReplayError", "new_replay_row", "replay_into", "start_replay_process"]

log = logging.getLogger(__name__)
REPLAY_TOLERANCE = 1e-9


class ReplayError(Exception):
    """The run cannot be replayed (a 409 with this message)."""


def new_replay_row(
    db: Engine, run_id: int, parameter_set_id: int | None, *, by: str, code_version: str = ""
) -> tuple[int, dict[str, Any]]:
    """The new run's row (state running) and the parameters it replays with: the parameter set's
    values, or the original's own (its snapshot). ReplayError when the original cannot be
    replayed (missing, still live, another telemetry layout, a replay of a replay is fine)."""
    with Session(db) as s:
        orig = s.get(Run, run_id)
        if orig is None:
            raise LookupError(f"no run {run_id}")
        if not RunState(orig.state).final:
            raise ReplayError(f"run {run_id} is {RunState(orig.state).value}: replay it once it has ended")
        why = layout_mismatch(orig)
        if why is not None:
            raise ReplayError(why)
        if orig.sample_count == 0:
            raise ReplayError(f"run {run_id} recorded no samples: there is nothing to replay")
        if parameter_set_id is not None:
            ps = s.get(ParameterSet, parameter_set_id)
            if ps is None:
                raise LookupError(f"no parameter set {parameter_set_id}")
            params = dict(ps.values)
            ps.locked = True
            s.add(ps)
        else:
            params = dict((orig.snapshot or {}).get("parameters", {}))
        new = Run(
            session_id=orig.session_id,
            state=RunState.RUNNING,
            mode="replay",
            scenario=orig.scenario,
            parameter_set_id=parameter_set_id if parameter_set_id is not None else orig.parameter_set_id,
            safety_limits_id=orig.safety_limits_id,
            snapshot={"parameters": json_safe(params), "mode": "replay", "replay_of": run_id},
            created_by=by,
            code_version=code_version,
            layout_signature=TELEMETRY.signature,
            started_at=utcnow(),
            replay_of=run_id,
        )
        s.add(new)
        s.commit()
        s.refresh(new)
        assert new.id is not None
        return new.id, params


def replay_into(db: Engine, run_id: int, new_id: int, parameters: dict[str, Any]) -> dict[str, Any]:
    """Replay run ``run_id`` into run ``new_id`` (made by :func:`new_replay_row`); returns its
    ``timing``. The new run ends completed, or failed with the reason."""
    t0 = time.perf_counter()
    try:
        with Session(db) as s:
            orig = s.get(Run, run_id)
            assert orig is not None
            scenario = dict(orig.scenario)
            events = [{"kind": e.kind, "cause": e.cause} for e in s.exec(select(Event).where(Event.run_id == run_id)).all()]
        writer = ChunkWriter(db, new_id, cycle_col=TELEMETRY.slices["cycle"].start)

        def store(rows: Any) -> None:
            writer.add(rows)
            if writer.buffered >= writer.chunk_rows * 8:
                writer.flush()

        res = replay(scenario, parameters, streamed_chunks(db, run_id), on_rows=store, recorded_events=events)
        engine_events = [
            Event(
                run_id=new_id,
                t_s=float(e["t_s"]),
                kind=str(e["kind"]),
                cause=str(e["cause"]),
                values=json_safe(e.get("values", {})),
            )  # type: ignore[arg-type]
            for e in res.events
        ]
        writer.flush(extra=list(engine_events))
        timing = {
            "cycles": res.cycles,
            "wall_s": time.perf_counter() - t0,
            "max_abs_diff": res.max_abs_diff,
            "equal_within_1e9": res.within(REPLAY_TOLERANCE),
            "live_parameter_changes": res.live_parameter_changes,
        }
        _end(db, new_id, RunState.COMPLETED, "", timing)
        return timing
    except Exception as err:
        log.exception("replay of run %d into run %d failed", run_id, new_id)
        _end(db, new_id, RunState.FAILED, f"the replay failed: {type(err).__name__}: {err}", {})
        raise


def _end(db: Engine, run_id: int, state: RunState, reason: str, timing: dict[str, Any]) -> None:
    with Session(db) as s:
        run = s.get(Run, run_id)
        assert run is not None
        run.state, run.reason, run.ended_at = state, reason, utcnow()
        run.timing = json_safe(timing)
        s.add(run)
        s.commit()


def _replay_main(db_url: str, run_id: int, new_id: int, parameters: dict[str, Any]) -> None:
    os.nice(10)  # below the service: the replay is a busy loop for a while
    db = make_engine(db_url)
    try:
        replay_into(db, run_id, new_id, parameters)
    except Exception:
        pass  # recorded in the run (failed, with the reason)
    finally:
        db.dispose()


def start_replay_process(db_url: str, run_id: int, new_id: int, parameters: dict[str, Any]) -> Any:
    """The replay in a process of its own (spawned; it ends by itself)."""
    ctx = process_context("server.replays")
    p = ctx.Process(target=_replay_main, args=(db_url, run_id, new_id, parameters), daemon=True, name=f"tawe-replay-{new_id}")
    p.start()
    return p
