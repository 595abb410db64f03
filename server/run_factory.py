"""Making a run: the one path from a request (or a protocol's block) to a run row with its engine
started and ready to arm (server.routers.runs, server.protocols)."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException
from sqlmodel import Session, col, select

from db.models import ParameterSet, Run, RunCreate, RunState, SafetyLimitsSet, json_safe
from db.models import Session as LabSession
from server.errors import invalid, invalid_many
from server.routers.sets import safety_limits_from
from server.subject_data import consent_refusal
from server.supervisor import RunSupervisor, SupervisorError
from tawe_engine.errors import ConfigError
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.machine import software_version
from tawe_lab.scenario import ScenarioError, parse_scenario
from tawe_lab.sim import check_feedback_shaping

__all__ = ["code_version", "new_run"]


def code_version() -> str:
    return software_version()


def new_run(
    db: Session,
    sup: RunSupervisor,
    body: RunCreate,
    *,
    mode: str,
    created_by: str,
    protocol: tuple[int, int] | None = None,
) -> Run:
    """A run of ``body`` (its scenario checked, its parameter set and the subject's safety limits
    applied) with its engine started and ready to arm. ``protocol``: (protocol id, block index)
    when a protocol's block runs it. Refusals: a 422 naming the field, a 409 (no consent on file
    for the session's subject; the supervisor)."""
    lab_session = db.get(LabSession, body.session_id)
    if lab_session is None:
        raise invalid("session_id", f"no session {body.session_id}")
    refusal = consent_refusal(db, lab_session.subject_id)
    if refusal is not None:
        raise HTTPException(409, refusal)
    try:
        sc = parse_scenario(body.scenario, "scenario")
    except ScenarioError as err:
        raise invalid_many([(("body", "scenario", *loc), msg) for loc, msg in err.problems]) from None
    try:  # the engine's checks that need more than the scenario's schema, before a worker starts
        check_feedback_shaping(sc, simulated=mode != "hardware")
    except ConfigError as err:
        raise invalid(f"scenario.{err.field}" if err.field else "scenario", str(err)) from None
    params: dict[str, Any] = {}
    ps = None
    if body.parameter_set_id is not None:
        ps = db.get(ParameterSet, body.parameter_set_id)
        if ps is None:
            raise invalid("parameter_set_id", f"no parameter set {body.parameter_set_id}")
        params.update(ps.values)
    # DESIGN.md §6: limits belong to a subject. A run uses a version of its session's subject's
    # limits (the latest when none is named); they replace every safety.* of the scenario and the
    # parameter set. A subject with no version yet runs with the scenario's [safety].
    # They go into the scenario's [safety], so the engine is built with them (the servos' current
    # limit too) and the run's scenario records what ran; a parameter set's safety.* apply after.
    lim_row = _limits_version(db, body.safety_limits_id, lab_session.subject_id)
    if lim_row is not None:
        try:
            lim = safety_limits_from(lim_row.limits)
        except ConfigError as err:  # stored before a bound was tightened: say so, never run with it
            raise invalid(
                "safety_limits_id",
                f"version {lim_row.version} of subject {lim_row.subject_id}'s safety limits no longer passes validation"
                f" ({err}); record a new version",
            ) from None
        sc = parse_scenario({**sc.model_dump(mode="json"), "safety": json_safe(lim.as_dict())}, "scenario")
    limits_used: dict[str, Any] = (
        {"source": "subject", "id": lim_row.id, "version": lim_row.version, "subject_id": lim_row.subject_id}
        if lim_row is not None
        else {"source": "scenario", "id": None, "version": None, "subject_id": lab_session.subject_id}
    )
    run = Run(
        session_id=body.session_id,
        scenario=sc.model_dump(mode="json"),
        parameter_set_id=body.parameter_set_id,
        safety_limits_id=lim_row.id if lim_row is not None else None,
        snapshot={"parameters": json_safe(params), "mode": mode, "safety_limits": limits_used},
        created_by=created_by,
        code_version=code_version(),
        layout_signature=TELEMETRY.signature,
        mode=mode,
        protocol_id=None if protocol is None else protocol[0],
        protocol_block=None if protocol is None else protocol[1],
    )
    db.add(run)
    db.commit()
    db.refresh(run)
    assert run.id is not None
    try:
        sup.create(run.id, sc.model_dump(mode="json"), params, duration_s=sc.run.duration_s)
    except (SupervisorError, Exception) as err:  # the engine could not start: the run failed, say why
        run.state, run.reason = RunState.FAILED, f"the engine did not start: {err}"
        db.add(run)
        db.commit()
        if isinstance(err, SupervisorError):
            raise HTTPException(409, run.reason) from None
        raise invalid(f"scenario.{err.field}" if isinstance(err, ConfigError) and err.field else "scenario", run.reason) from None
    run.snapshot = {**run.snapshot, "scheduling": sup.scheduling}  # what the engine of this run got (docs/engine.md)
    db.add(run)
    if ps is not None:
        ps.locked = True
        db.add(ps)
    db.commit()
    db.refresh(run)
    return run


def _limits_version(db: Session, limits_id: int | None, subject_id: int) -> SafetyLimitsSet | None:
    """The named version (which must be one of ``subject_id``'s), else the subject's latest, else None."""
    if limits_id is not None:
        row = db.get(SafetyLimitsSet, limits_id)
        if row is None:
            raise invalid("safety_limits_id", f"no safety limits {limits_id}")
        if row.subject_id != subject_id:
            raise invalid(
                "safety_limits_id",
                f"safety limits {limits_id} belong to subject {row.subject_id}, not to this session's subject {subject_id}",
            )
        return row
    q = select(SafetyLimitsSet).where(SafetyLimitsSet.subject_id == subject_id).order_by(col(SafetyLimitsSet.version).desc())
    return db.exec(q).first()
