"""A session's pre-session checklist (issue #24) and the arm gate it is.

Before the exoskeleton of a person is armed in a session, five things are on record for that
session: the device self-test passed (run from the session's page, server.selftests), the straps
and fit checked, the skin checked, the E-STOP tested, the subject briefed. The four by hand are
ticks (db.models.ChecklistEntry, append-only: the newest entry of an item is its state, and a
tick can be taken back); the self-test is the newest self-test of the session having passed.
Until all five hold, arming a run of the session (``POST /runs/{id}/arm``) and starting a
protocol (which arms its blocks) answer 409 with what is missing, unless an admin has overridden
the checklist for the session, with a reason, which the audit log keeps. A bench subject (a
simulated subject, the device on a test stand) has no checklist to complete. A run with the active
term on also needs the session's actuator check passed (server.actuator_check).
"""

from __future__ import annotations

from typing import Any

from sqlmodel import Session, col, select

from db.models import (
    CHECK_ITEMS,
    OVERRIDE_ITEM,
    SELFTEST_ITEM,
    ChecklistEntry,
    ChecklistItemPublic,
    ChecklistPublic,
    SelfTest,
    SelfTestState,
    Subject,
)
from db.models import Session as LabSession
from server.actuator_check import actuator_refusal, uses_active_term

__all__ = ["SELFTEST_LABEL", "arm_refusal", "checklist"]

SELFTEST_LABEL = "device self-test passed"


def _item(e: ChecklistEntry | None, item: str, label: str) -> ChecklistItemPublic:
    if e is None:
        return ChecklistItemPublic(item=item, label=label, done=False)
    return ChecklistItemPublic(item=item, label=label, done=e.done, by=e.by, at=e.at, note=e.note)


def checklist(db: Session, session_id: int) -> ChecklistPublic:
    """The session's checklist as it stands (LookupError: no such session)."""
    ses = db.get(LabSession, session_id)
    if ses is None:
        raise LookupError(f"no session {session_id}")
    subj = db.get(Subject, ses.subject_id)
    newest: dict[str, ChecklistEntry] = {}
    for e in db.exec(select(ChecklistEntry).where(ChecklistEntry.session_id == session_id).order_by(col(ChecklistEntry.id))):
        newest[e.item] = e
    test = db.exec(select(SelfTest).where(SelfTest.session_id == session_id).order_by(col(SelfTest.id).desc())).first()
    passed = test is not None and test.state == SelfTestState.PASSED.value
    selftest_item = ChecklistItemPublic(
        item=SELFTEST_ITEM,
        label=SELFTEST_LABEL,
        done=passed,
        by=test.started_by if test is not None else "",
        at=(test.ended_at or test.started_at) if test is not None else None,
        note=""
        if test is None
        else f"self-test {test.id}: {test.state}" + (f" ({'; '.join(test.problems)})" if test.problems else ""),
    )
    items = [selftest_item, *(_item(newest.get(k), k, label) for k, label in CHECK_ITEMS.items())]
    missing = [i.label for i in items if not i.done]
    over = newest.get(OVERRIDE_ITEM)
    override = _item(over, OVERRIDE_ITEM, "overridden by an admin") if over is not None and over.done else None
    required = subj is None or subj.kind == "person"
    return ChecklistPublic(
        session_id=session_id,
        required=required,
        items=items,
        complete=not missing,
        missing=missing,
        override=override,
        armable=not required or not missing or override is not None,
    )


def arm_refusal(db: Session, session_id: int, scenario: dict[str, Any] | None = None) -> str | None:
    """Why a run of the session with ``scenario`` may not be armed, or None: the checklist
    incomplete (any run), or no passed actuator check (a run with the active term on,
    server.actuator_check)."""
    state = checklist(db, session_id)
    if state.armable:
        return actuator_refusal(db, session_id) if uses_active_term(scenario) else None
    return (
        f"the pre-session checklist of session {session_id} is incomplete ({', '.join(state.missing)}):"
        f" complete it on the session's page (or an admin overrides it: POST /sessions/{session_id}/checklist/override)"
    )
