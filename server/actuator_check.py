"""The actuator check before tremor is measured with the active term (issue #24).

With the subject at rest and the exoskeleton on, the device must not add oscillation: the 3-12 Hz
power of the wrist with the exoskeleton on (a run of the session with the controller passive —
IO-RAC without the BMFLC — or transparent) over that of the subject's exo-off rest recording,
per DOF (the same band power as every metric, server.run_metrics), must not exceed ``max_ratio``
(default 1: no more tremor-band power than with the exoskeleton off; a lab that wants room for
the variability of two rest recordings sets more). The check is stored (db.models.ActuatorCheck)
and the newest one of the session decides: until one has passed, arming a person's run with the
active term on (``controller.active``, a protocol's active blocks) is refused with the reason, as
the checklist's gate is (server.checklist.arm_refusal). Passive and transparent runs are what
the check is made from, so they are not gated by it. Bench subjects need none.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import ActuatorCheck, Run, RunState, Subject
from db.models import Session as LabSession
from server.run_metrics import controller_kind, newest_off_run, run_metrics

__all__ = ["ActuatorCheckError", "actuator_refusal", "check_actuators", "uses_active_term"]

DOFS = ("WFE", "RUD")


class ActuatorCheckError(Exception):
    """The check cannot be made from these runs (why, for a 409)."""


def uses_active_term(scenario: dict[str, Any] | None) -> bool:
    """The scenario runs IO-RAC with its active term (the BMFLC) on."""
    ctl = (scenario or {}).get("controller") or {}
    return ctl.get("kind") == "iorac" and bool(ctl.get("active", False))


def check_actuators(
    engine: Engine, s: Session, session_id: int, run_id: int, off_run_id: int | None, max_ratio: float, *, by: str
) -> ActuatorCheck:
    """The check of ``run_id`` (this session's, ended, exoskeleton on without the active term)
    against ``off_run_id`` (or the subject's newest off recording before it), stored."""
    ses = s.get(LabSession, session_id)
    run = s.get(Run, run_id)
    if ses is None:
        raise LookupError(f"no session {session_id}")
    if run is None or run.session_id != session_id:
        raise ActuatorCheckError(f"run {run_id} is not a run of session {session_id}")
    if not RunState(run.state).final or run.sample_count == 0:
        raise ActuatorCheckError(f"run {run_id} is {run.state} with {run.sample_count} samples: check an ended run")
    kind = controller_kind(run)
    if kind == "off" or uses_active_term(run.scenario):
        raise ActuatorCheckError(
            f"run {run_id} has the controller {kind}{' with the active term' if kind == 'iorac' else ''}: the check is"
            " made at rest with the exoskeleton on without the active term (passive or transparent)"
        )
    off = s.get(Run, off_run_id) if off_run_id is not None else newest_off_run(s, run)
    if off is None:
        raise ActuatorCheckError(
            f"no exo-off rest recording of the subject before run {run_id}: record one (the controller off) first"
        )
    off_ses = s.get(LabSession, off.session_id)
    if off_ses is None or off_ses.subject_id != ses.subject_id or controller_kind(off) != "off" or off.sample_count == 0:
        raise ActuatorCheckError(f"run {off.id} is not an exo-off recording of this subject with samples")
    assert off.id is not None
    p_on = run_metrics(engine, run_id)["tremor_band_power_rad2"]
    p_off = run_metrics(engine, off.id)["tremor_band_power_rad2"]
    if None in p_on or None in p_off or not all(p > 0 for p in p_off):
        raise ActuatorCheckError(f"runs {run_id} and {off.id} are too short for a 3-12 Hz power (at least 64 samples after 2 s)")
    ratio = [float(a / b) for a, b in zip(p_on, p_off, strict=True)]
    over = [f"{DOFS[j]} ×{ratio[j]:.2f}" for j in range(2) if ratio[j] > max_ratio]
    message = (
        f"the exoskeleton adds oscillation at rest: 3-12 Hz power {', '.join(over)} that of the exo-off rest"
        f" recording (run {off.id}), above {max_ratio:g}"
        if over
        else f"no oscillation added: 3-12 Hz power WFE ×{ratio[0]:.2f}, RUD ×{ratio[1]:.2f} the exo-off rest recording"
        f" (run {off.id}), at most {max_ratio:g}"
    )
    row = ActuatorCheck(
        session_id=session_id,
        run_id=run_id,
        off_run_id=off.id,
        ratio=ratio,
        max_ratio=max_ratio,
        passed=not over,
        message=message,
        by=by,
    )
    s.add(row)
    s.commit()
    s.refresh(row)
    return row


def actuator_refusal(s: Session, session_id: int) -> str | None:
    """Why the active term may not be armed in the session (no passed actuator check), or None
    (a bench subject's session needs none)."""
    ses = s.get(LabSession, session_id)
    subj = None if ses is None else s.get(Subject, ses.subject_id)
    if subj is not None and subj.kind != "person":
        return None
    last = s.exec(
        select(ActuatorCheck).where(ActuatorCheck.session_id == session_id).order_by(col(ActuatorCheck.id).desc())
    ).first()
    if last is not None and last.passed:
        return None
    why = "none has been made" if last is None else f"the last one failed: {last.message}"
    return (
        f"the actuator check of session {session_id} has not passed ({why}): record the subject at rest with the"
        f" exoskeleton on (passive) and check it against the exo-off rest recording on the session's page"
        f" (POST /sessions/{session_id}/actuator-checks) before the active term is armed"
    )
