"""/sessions/{id}/checklist and /sessions/{id}/selftests: a session's pre-session checklist, its
ticks, an admin's override, and the device self-tests run for it (server.checklist,
server.selftests)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path, Request
from sqlmodel import col, select

from db.models import (
    CHECK_ITEMS,
    OVERRIDE_ITEM,
    ChecklistEntry,
    ChecklistOverride,
    ChecklistPublic,
    ChecklistTick,
    SelfTest,
    SelfTestPublic,
)
from server.checklist import checklist
from server.deps import Admin, DbSession, Operator, PathId, Viewer
from server.errors import errors
from server.routers.sessions import session_row
from server.selftests import SelfTestBusy, SelfTestRunner

router = APIRouter(prefix="/sessions", tags=["checklist"])
Item = Literal["straps_fit", "skin", "estop_tested", "briefed"]
assert set(Item.__args__) == set(CHECK_ITEMS)  # type: ignore[attr-defined]


async def get_selftests(request: Request) -> SelfTestRunner:
    r: SelfTestRunner = request.app.state.selftests
    return r


SelfTests = Annotated[SelfTestRunner, Depends(get_selftests)]


@router.get("/{session_id}/checklist", response_model=ChecklistPublic, responses=errors(404))
def get_checklist(session_id: PathId, db: DbSession, _: Viewer) -> ChecklistPublic:
    session_row(db, session_id)
    return checklist(db, session_id)


@router.put("/{session_id}/checklist/{item}", response_model=ChecklistPublic, responses=errors(404))
def tick(
    session_id: PathId,
    item: Annotated[Item, Path(description="straps_fit, skin, estop_tested or briefed (the self-test is run, not ticked)")],
    body: ChecklistTick,
    db: DbSession,
    who: Operator,
    request: Request,
) -> ChecklistPublic:
    """Tick an item (or take the tick back with ``done: false``); who and when are kept."""
    session_row(db, session_id)
    db.add(ChecklistEntry(session_id=session_id, item=item, done=body.done, note=body.note, by=who.name))
    db.commit()
    request.state.audit_detail = f"checklist of session {session_id}: {CHECK_ITEMS[item]} {'done' if body.done else 'taken back'}"
    return checklist(db, session_id)


@router.post("/{session_id}/checklist/override", response_model=ChecklistPublic, responses=errors(404))
def override(session_id: PathId, body: ChecklistOverride, db: DbSession, who: Admin, request: Request) -> ChecklistPublic:
    """An admin lets the session's runs be armed with the checklist incomplete; the reason and
    what was missing go into the audit log."""
    session_row(db, session_id)
    missing = checklist(db, session_id).missing
    db.add(ChecklistEntry(session_id=session_id, item=OVERRIDE_ITEM, done=True, note=body.reason, by=who.name))
    db.commit()
    request.state.audit_detail = (
        f"checklist of session {session_id} overridden by {who.name!r} with {', '.join(missing) or 'nothing'} missing:"
        f" {body.reason}"
    )
    return checklist(db, session_id)


@router.delete("/{session_id}/checklist/override", response_model=ChecklistPublic, responses=errors(404))
def withdraw_override(session_id: PathId, db: DbSession, who: Admin, request: Request) -> ChecklistPublic:
    session_row(db, session_id)
    db.add(ChecklistEntry(session_id=session_id, item=OVERRIDE_ITEM, done=False, by=who.name))
    db.commit()
    request.state.audit_detail = f"override of session {session_id}'s checklist withdrawn by {who.name!r}"
    return checklist(db, session_id)


@router.post("/{session_id}/selftests", response_model=SelfTestPublic, status_code=202, responses=errors(404, 409))
def start_selftest(session_id: PathId, db: DbSession, who: Operator, runner: SelfTests) -> SelfTest:
    """Run the device self-test for the session (quick: about 15-20 s): the emulated devices in
    sim mode, the service's ports in hardware mode. 409 while a run is live or another self-test
    runs. Poll ``GET /sessions/{id}/selftests/{test_id}`` for its end."""
    session_row(db, session_id)
    try:
        test_id = runner.start(session_id, by=who.name)
    except SelfTestBusy as err:
        raise HTTPException(409, str(err)) from None
    row = db.get(SelfTest, test_id)
    assert row is not None
    return row


@router.get("/{session_id}/selftests", response_model=list[SelfTestPublic], responses=errors(404))
def list_selftests(session_id: PathId, db: DbSession, _: Viewer) -> list[SelfTest]:
    session_row(db, session_id)
    return list(db.exec(select(SelfTest).where(SelfTest.session_id == session_id).order_by(col(SelfTest.id))).all())


@router.get("/{session_id}/selftests/{test_id}", response_model=SelfTestPublic, responses=errors(404))
def get_selftest(session_id: PathId, test_id: PathId, db: DbSession, _: Viewer) -> SelfTest:
    row = db.get(SelfTest, test_id)
    if row is None or row.session_id != session_id:
        raise HTTPException(404, f"no self-test {test_id} in session {session_id}")
    return row
