"""/runs: create with a scenario (+ parameter set, safety limits), drive the lifecycle, read
events and samples back, export."""

from __future__ import annotations

import asyncio
import io
import json
import time
from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, Field
from sqlalchemy.exc import SQLAlchemyError
from sqlmodel import Session, col, select

from db.models import MAX_ID, Event, Protocol, Run, RunCreate, RunPublic, RunState, SafetyLimitsSet
from db.models import Session as LabSession
from db.records import layout_mismatch
from db.samples import iter_chunks
from server.auth import Principal
from server.checklist import arm_refusal
from server.deps import Admin, DbSession, Operator, OperatorOnLoop, PathId, QueryId, Viewer, get_supervisor
from server.errors import errors
from server.mat_export import write_run_mat
from server.replays import ReplayError, new_replay_row, start_replay_process
from server.rom import ROM_CONTROLLERS, RomError, propose_rom
from server.routers.protocols import blinded_for, redact_run
from server.run_factory import code_version, new_run
from server.run_metrics import (
    controller_kind,
    feedback_advice,
    newest_off_run,
    run_metrics_against_off,
    run_series,
    run_spectrum,
)
from server.streaming import file_blocks, streamed_chunks, write_parquet
from server.supervisor import RunSupervisor, SupervisorError
from tawe_engine.signals import TREMOR_BAND_HZ, windowed_band_power
from tawe_engine.telemetry import TELEMETRY

router = APIRouter(prefix="/runs", tags=["runs"])
Sup = Annotated[RunSupervisor, Depends(get_supervisor)]


class Marker(BaseModel):
    label: str = Field(min_length=1, max_length=200)


class ReplayBody(BaseModel):
    parameter_set_id: int | None = Field(default=None, ge=1, le=MAX_ID, description="replay with these (default: the run's own)")


class EstopBody(BaseModel):
    reason: str = Field(default="", max_length=500)


@router.post("", response_model=RunPublic, status_code=201, responses=errors(409))
def create_run(body: RunCreate, db: DbSession, sup: Sup, who: Operator, request: Request) -> Run:
    return new_run(db, sup, body, mode=request.app.state.settings.mode, created_by=who.name)


@router.get("", response_model=list[RunPublic])
def list_runs(db: DbSession, who: Viewer, session_id: QueryId = None) -> list[Run | RunPublic]:
    q = select(Run).order_by(col(Run.id))
    if session_id is not None:
        q = q.where(Run.session_id == session_id)
    return [_as_shown(db, r, who) for r in db.exec(q).all()]


@router.get("/{run_id}", response_model=RunPublic, responses=errors(404))
def get_run(run_id: PathId, db: DbSession, who: Viewer) -> Run | RunPublic:
    """A run; a block of a blinded protocol shows no controller (its condition) to viewers and
    operators until the protocol ends (server.routers.protocols)."""
    return _as_shown(db, run_row(db, run_id), who)


def run_row(db: Session, run_id: int) -> Run:
    """The run's row (404 when there is none)."""
    run = db.get(Run, run_id)
    if run is None:
        raise HTTPException(404, f"no run {run_id}")
    return run


def _blinding(db: Session, run: Run, who: Principal) -> Protocol | None:
    """The protocol whose blinding hides this run's condition from ``who`` now, or None."""
    proto = None if run.protocol_id is None else db.get(Protocol, run.protocol_id)
    return proto if proto is not None and blinded_for(proto, who) else None


def _as_shown(db: Session, run: Run, who: Principal) -> Run | RunPublic:
    if _blinding(db, run, who) is None:
        return run
    return RunPublic.model_validate(
        run, update={"scenario": redact_run(run.scenario), "snapshot": {**run.snapshot, "parameters": {"blinded": True}}}
    )


T = TypeVar("T")


def _command(run_id: int, db: Session, who: Principal, call: Callable[[], T], *, ends_run: bool = False) -> tuple[Run, T | None]:
    """Run ``call`` (a supervisor request) on run ``run_id`` and return the run as it is then,
    with what ``call`` returned. A refusal is a 409. A request that ends the run (stop, e-stop)
    on a run that has already ended returns it unchanged: nothing moves, nothing changes."""
    run = run_row(db, run_id)
    if ends_run and RunState(run.state).final:
        return run, None
    try:
        out = call()
    except SupervisorError as err:
        raise HTTPException(409, str(err)) from None
    db.expire_all()
    return run_row(db, run_id), out


@router.post("/{run_id}/replay", response_model=RunPublic, status_code=201, responses=errors(404, 409))
def replay_run(run_id: PathId, request: Request, db: DbSession, who: Operator, body: ReplayBody | None = None) -> Run:
    """Feed the run's recorded inputs (sensor frames, periods, its state changes) through the
    pipeline again, open loop, with ``parameter_set_id``'s values or the run's own, into a new run
    (mode "replay", ``replay_of`` this one). It starts at once in a process of its own (no devices:
    the E-STOP latch does not stop it) and answers with the new run, ``running``; poll it until
    ``final``: its ``timing`` has ``max_abs_diff`` per channel against this run (0 with the run's
    own parameters; tawe_lab.replay says what is and is not replayed)."""
    ps_id = body.parameter_set_id if body is not None else None
    try:
        new_id, params = new_replay_row(request.app.state.db, run_id, ps_id, by=who.name, code_version=code_version())
    except LookupError as err:
        raise HTTPException(404, str(err)) from None
    except ReplayError as err:
        raise HTTPException(409, str(err)) from None
    request.app.state.replays.append(start_replay_process(request.app.state.settings.db_url, run_id, new_id, params))
    db.expire_all()
    return run_row(db, new_id)


@router.post("/{run_id}/arm", response_model=RunPublic, responses=errors(404, 409))
def arm(run_id: PathId, db: DbSession, sup: Sup, who: Operator) -> Run:
    """Arm: torque on at zero output. A person's run needs the session's pre-session checklist
    complete (or overridden by an admin), and with the active term on a passed actuator check:
    409 saying what is missing (server.checklist, server.actuator_check)."""
    run = db.get(Run, run_id)
    refusal = None if run is None or run.mode == "replay" else arm_refusal(db, run.session_id, run.scenario)
    if refusal is not None:
        raise HTTPException(409, refusal)
    return _command(run_id, db, who, lambda: sup.command(run_id, "arm", by=who.name))[0]


@router.post("/{run_id}/start", response_model=RunPublic, responses=errors(404, 409))
def start(run_id: PathId, db: DbSession, sup: Sup, who: Operator) -> Run:
    return _command(run_id, db, who, lambda: sup.command(run_id, "start", by=who.name))[0]


@router.post("/{run_id}/stop", response_model=RunPublic, responses=errors(404, 409))
def stop(run_id: PathId, db: DbSession, sup: Sup, who: Operator) -> Run:
    return _command(run_id, db, who, lambda: sup.command(run_id, "stop", by=who.name), ends_run=True)[0]


@router.post("/{run_id}/estop", response_model=RunPublic, responses=errors(404, 409))
async def estop(
    run_id: PathId, sup: Sup, who: OperatorOnLoop, request: Request, response: Response, body: EstopBody | None = None
) -> Run | Response:
    """E-stop: torque off at once, the run aborted with the reason (any role that can operate).

    The fast path: on the event loop, as soon as the caller is known, the e-stop goes to the
    engine (which trips on its next cycle); ending the run (the last chunk, the state, the latch)
    follows in a worker thread. Headers, on the service's wall clock: ``X-TAWE-Received-At-Epoch-Ms``
    (the request arrived), ``X-TAWE-Sent-At-Epoch-Ms`` (the e-stop left for the engine, the
    caller authorized), ``X-TAWE-Safe-At-Epoch-Ms`` (the engine's cycle that switched torque
    off ended, its own timestamp) and ``X-TAWE-After-Safe-Ms`` (how long this request took after
    that)."""
    reason = body.reason if body else ""
    sent_epoch = time.time()  # before the pipe write: the engine, at a higher priority, can be safe
    sent = sup.send_estop(run_id, by=who.name, reason=reason)  # before this thread runs again
    try:
        run, safe_epoch = await asyncio.to_thread(_estop_and_end, request, sup, run_id, who, reason, sent)
    except SQLAlchemyError:  # fail-safe: the stop itself succeeded; the record follows when the database answers
        if sent is None:
            raise
        return JSONResponse(
            {
                "id": run_id,
                "state": RunState.ABORTED.value,
                "final": False,
                "detail": "torque off and the E-STOP latched; the database did not answer: the run's end is stored when it does",
            },
            headers=_safe_headers(sup.safe_epoch(run_id), sent_epoch, request),
        )
    response.headers.update(_safe_headers(safe_epoch, sent_epoch if sent is not None else None, request))
    return run


def _safe_headers(safe_epoch: float | None, sent_epoch: float | None, request: Request) -> dict[str, str]:
    """The e-stop's instants on the service's wall clock (the docstring of :func:`estop`)."""
    if safe_epoch is None:
        return {}
    out = {
        "X-TAWE-Safe-At-Epoch-Ms": f"{safe_epoch * 1e3:.1f}",
        "X-TAWE-After-Safe-Ms": f"{max(0.0, time.time() - safe_epoch) * 1e3:.1f}",
    }
    if sent_epoch is not None:  # the message left for the engine (auth done)
        out["X-TAWE-Sent-At-Epoch-Ms"] = f"{sent_epoch * 1e3:.1f}"
    received = getattr(request.state, "received_epoch", None)
    if received is not None:  # when the service got the request (before auth and the route)
        out["X-TAWE-Received-At-Epoch-Ms"] = f"{received * 1e3:.1f}"
    return out


def _estop_and_end(
    request: Request, sup: RunSupervisor, run_id: int, who: Principal, reason: str, sent: int | None
) -> tuple[Run, float | None]:
    """End the live run aborted (no database before the latch: RunSupervisor.estop), then read
    it back; a run that is not the live one is answered as :func:`_command` does (404, or the
    ended run unchanged)."""
    safe: float | None = None
    if sup.is_live(run_id) or sent is not None:
        try:
            safe = sup.estop(run_id, by=who.name, reason=reason, sent=sent)[1]
        except SupervisorError:
            pass  # not the active run (any longer): _command says what it is
    with Session(request.app.state.db) as db:
        run, _ = _command(run_id, db, who, lambda: sup.estop(run_id, by=who.name, reason=reason, sent=None), ends_run=True)
        # ended already (by the relay's e-stop, or above): when an e-stop found the engine safe
        return run, safe if safe is not None else sup.safe_epoch(run_id)


@router.post("/{run_id}/clear-estop", response_model=RunPublic, responses=errors(404, 409))
def clear_estop(run_id: PathId, db: DbSession, sup: Sup, who: Admin) -> Run:
    """Release the E-STOP latch this run set (admins only): until then no run can be created
    (DESIGN.md §6). Idempotent when nothing is latched; 409 when another run holds the latch."""
    run = run_row(db, run_id)
    try:
        sup.clear_estop(run_id, by=who.name)
    except SupervisorError as err:
        raise HTTPException(409, str(err)) from None
    return run


@router.post("/{run_id}/markers", status_code=201, responses=errors(404, 409))
def add_marker(run_id: PathId, body: Marker, db: DbSession, sup: Sup, who: Operator) -> dict[str, Any]:
    run_row(db, run_id)
    try:
        sup.marker(run_id, body.label)
    except SupervisorError as err:
        raise HTTPException(409, str(err)) from None
    return {"run_id": run_id, "label": body.label}


@router.get("/{run_id}/events", responses=errors(404))
def list_events(run_id: PathId, db: DbSession, _: Viewer) -> list[dict[str, Any]]:
    run_row(db, run_id)
    rows = db.exec(select(Event).where(Event.run_id == run_id).order_by(col(Event.id))).all()
    return [{"id": e.id, "t_s": e.t_s, "kind": e.kind, "cause": e.cause, "values": e.values} for e in rows]


def _chunks(db: DbSession, run_id: int) -> Iterator[np.ndarray]:
    return iter_chunks(db, run_id)


def _same_layout(run: Run) -> None:
    """Samples are decoded with this version's telemetry layout: refuse a run stored with another
    one rather than label its columns wrongly."""
    why = layout_mismatch(run)
    if why is not None:
        raise HTTPException(409, f"{why} (export it with the version that recorded it)")


@router.get("/{run_id}/samples", responses={**errors(404, 409), 200: {"content": {"application/json": {}}}})
def samples(
    run_id: PathId,
    request: Request,
    db: DbSession,
    _: Viewer,
    start: Annotated[int, Query(ge=0, description="first sample index")] = 0,
    stop: Annotated[int | None, Query(ge=0, description="one past the last sample index")] = None,
    every: Annotated[int, Query(ge=1, le=10000, description="keep every n-th sample")] = 1,
) -> StreamingResponse:
    """``{"run_id", "start", "stop", "every", "columns": [...], "rows": [[...], ...]}`` (NaN as
    null), streamed chunk by chunk so a large download never holds the interpreter for long (the
    engine's heartbeat thread lives in this process), in constant memory."""
    run = run_row(db, run_id)
    _same_layout(run)
    end = run.sample_count if stop is None else min(stop, run.sample_count)
    head = json.dumps({"run_id": run_id, "start": start, "stop": end, "every": every, "columns": TELEMETRY.column_names()})

    def body() -> Iterator[str]:
        yield head[:-1] + ', "rows": ['
        k, first, offset = 0, True, start  # offset: the next sample index to keep
        for rows in streamed_chunks(request.app.state.db, run_id):
            if k >= end:
                break
            lo, hi = k, k + rows.shape[0]
            k = hi
            if hi <= max(start, offset) or lo >= end:
                continue
            a = max(offset, lo)
            sel = rows[a - lo : min(end, hi) - lo : every]
            if sel.shape[0] == 0:
                continue
            offset = a + sel.shape[0] * every
            txt = json.dumps(np.where(np.isfinite(sel), sel, np.nan).tolist()).replace("NaN", "null")
            yield ("" if first else ",") + txt[1:-1]
            first = False
        yield "]}"

    return StreamingResponse(body(), media_type="application/json")


def _nulls(a: np.ndarray) -> list[list[float | None]]:
    """Rows of floats with NaN as None (JSON null)."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in a]


class TremorPower(BaseModel):
    run_id: int
    window_s: float
    band_hz: list[float] = Field(min_length=2, max_length=2, description="[low, high] Hz")
    t_s: list[float] = Field(description="engine time at each window's centre")
    measured_rad2: list[list[float | None]] = Field(description="[wfe, rud] band power of y (the WKI's wrist angles) per window")
    true_rad2: list[list[float | None]] | None = Field(description="the same of the true wrist angles (simulation only)")


@router.get("/{run_id}/tremor", response_model=TremorPower, responses=errors(404, 409))
def tremor(
    run_id: PathId,
    db: DbSession,
    _: Viewer,
    window_s: Annotated[float, Query(ge=0.5, le=60.0, description="window length")] = 2.0,
) -> dict[str, Any]:
    """Tremor-band (3-12 Hz) power of the wrist angles over consecutive windows of the whole run
    (the run-history plot; the same estimate as `tawe sim`'s metrics, tawe_engine.signals)."""
    run = run_row(db, run_id)
    _same_layout(run)
    sl = TELEMETRY.slices
    cols = [sl["t_s"].start, *range(sl["rho_rad"].start, sl["rho_rad"].stop)]
    cols += list(range(sl["sim_rho_true_rad"].start, sl["sim_rho_true_rad"].stop))
    parts = [rows[:, cols] for rows in _chunks(db, run_id)]
    data = np.vstack(parts) if parts else np.empty((0, len(cols)))
    # the engine's nominal rate: its clock is cycle × nominal period
    fs = 1.0 / float(np.median(np.diff(data[:, 0]))) if data.shape[0] > 1 else 250.0
    if data.shape[0] >= max(8, round(window_s * fs)):
        centre, power = windowed_band_power(data[:, 1:], fs, window_s)
        t = np.interp(centre, np.arange(data.shape[0]), data[:, 0]).tolist()
    else:
        t, power = [], np.empty((0, 4))
    has_true = bool(np.isfinite(power[:, 2:]).any())
    return {
        "run_id": run_id,
        "window_s": window_s,
        "band_hz": list(TREMOR_BAND_HZ),
        "t_s": t,
        "measured_rad2": _nulls(power[:, :2]),
        "true_rad2": _nulls(power[:, 2:]) if has_true else None,
    }


class TremorMetrics(BaseModel):
    """One recording's tremor, as a clinician reads it (server.run_metrics)."""

    analysed_s: float = Field(description="seconds analysed: the whole run, or from 2 s after the controller started")
    peak_hz: list[float | None] = Field(description="[wfe, rud] the tremor's peak frequency within 3-12 Hz")
    tremor_band_power_rad2: list[float | None] = Field(description="[wfe, rud] power within 3-12 Hz")
    tremor_rms_deg: list[float | None] = Field(description="[wfe, rud] RMS amplitude within 3-12 Hz, degrees")
    voluntary_tracking_rms_deg: list[float] | None = Field(description="[wfe, rud] against the intended movement (simulation)")
    max_abs_u_nm: float


class RunMetrics(BaseModel):
    run_id: int
    controller: str = Field(description='the controller\'s kind ("blinded" never: a blinded block is refused)')
    metrics: TremorMetrics
    off_run_id: int | None = Field(description="the exo-off recording the reduction is read against (null: none)")
    off_metrics: TremorMetrics | None
    reduction_vs_off: dict[str, float] | None = Field(description='{"wfe", "rud"}: 1 − power / the off recording\'s power')


@router.get("/{run_id}/metrics", response_model=RunMetrics, responses=errors(404, 409))
def metrics(
    run_id: PathId,
    request: Request,
    db: DbSession,
    who: Viewer,
    against: Annotated[
        int | None, Query(ge=1, le=MAX_ID, description="the off recording (default: the subject's newest)")
    ] = None,
) -> dict[str, Any]:
    """The run's tremor per DOF — peak frequency, band power, RMS amplitude in degrees — with the
    voluntary tracking error (simulation) and the largest torque, and the reduction against the
    subject's exo-off recording: ``against``, or the subject's newest ended run with the
    controller off recorded before this one. In simulation the true wrist angle is judged, on the
    device the measured one. A block of a blinded protocol is refused while it is blinded to you
    (409: its reduction would tell its condition)."""
    run = run_row(db, run_id)
    _same_layout(run)
    if (proto := _blinding(db, run, who)) is not None:
        raise HTTPException(409, f"run {run_id} is a block of blinded protocol {proto.id}: its metrics wait for the end")
    off: Run | None = None
    if against is not None:
        off = run_row(db, against)
        same = db.get(LabSession, off.session_id), db.get(LabSession, run.session_id)
        if same[0] is None or same[1] is None or same[0].subject_id != same[1].subject_id:
            raise HTTPException(409, f"run {against} is another subject's: a reduction is read against the same subject")
        _same_layout(off)
    return {"run_id": run_id, "controller": controller_kind(run), **run_metrics_against_off(request.app.state.db, db, run, off)}


class Spectrum(BaseModel):
    run_id: int
    f_hz: list[float] = Field(description="frequencies up to 20 Hz (0.25 Hz apart: 4 s Welch segments)")
    psd_deg2_hz: list[list[float]] = Field(
        description="[wfe, rud]: the judged wrist angle's PSD (deg²/Hz) over the analysed rows"
    )
    off_run_id: int | None = Field(description="the exo-off recording its reduction is read against (null: none)")
    off_psd_deg2_hz: list[list[float]] | None = Field(
        description="the same of that recording, interpolated at this run's frequencies"
    )
    feedback_advice: dict[str, Any] | None = Field(
        description="which feedback suits the subject, from the exo-off recording (this run when it is one, else"
        ' off_run_id): {"off_run_id", "recommended" ("shaped" | "wide_band"), "controller" (its [controller] keys),'
        ' "high_fraction" {wfe, rud} (the 3-12 Hz power\'s share above 6.5 Hz), "peak_hz" {wfe, rud}, "rule"};'
        ' null without one (docs/control.md "Shaping the feedback")'
    )


@router.get("/{run_id}/spectrum", response_model=Spectrum, responses=errors(404, 409))
def spectrum(run_id: PathId, request: Request, db: DbSession, who: Viewer) -> dict[str, Any]:
    """The run's tremor spectrum as the metrics judge it (the true wrist angle in simulation, the
    measured one on the device, from 2 s after the controller starts), with the subject's exo-off
    recording's for comparison. 409 while blinded to you, and with fewer than 64 analysed rows."""
    run = run_row(db, run_id)
    _same_layout(run)
    if (proto := _blinding(db, run, who)) is not None:
        raise HTTPException(409, f"run {run_id} is a block of blinded protocol {proto.id}: its spectrum waits for the end")
    engine = request.app.state.db
    series = run_series(engine, run_id)
    sp = run_spectrum(series)
    if sp is None:
        raise HTTPException(409, f"run {run_id} has fewer than 64 analysed rows: no spectrum")
    off = newest_off_run(db, run)
    off_series = None if off is None or off.id is None else run_series(engine, off.id)
    off_sp = None if off_series is None else run_spectrum(off_series)
    # the off recording's PSD at this run's frequencies (a shorter recording has coarser bins)
    off_psd = None if off_sp is None else [np.interp(sp[0], off_sp[0], off_sp[1][j]).tolist() for j in range(2)]
    # the advice reads the exo-off recording: this run when it is one, else the one compared against
    advice_run, advice_series = (run_id, series) if controller_kind(run) == "off" else (off.id if off else None, off_series)
    advice = None if advice_series is None else feedback_advice(advice_series)
    return {
        "run_id": run_id,
        "f_hz": sp[0].tolist(),
        "psd_deg2_hz": sp[1].tolist(),
        "off_run_id": None if off_psd is None or off is None else off.id,
        "off_psd_deg2_hz": off_psd,
        "feedback_advice": None if advice is None else {"off_run_id": advice_run, **advice},
    }


class RomProposal(BaseModel):
    run_id: int
    subject_id: int
    controller: str
    observed_deg: list[list[float]] = Field(description="[[lo, hi] WFE, [lo, hi] RUD]: 0.5th-99.5th percentiles of y")
    soft_deg: list[list[float]] = Field(description="the proposed soft limits: the observed range")
    hard_deg: list[list[float]] = Field(description="the proposed hard limits: the observed range widened by the margin")
    soft_rad: list[list[float]]
    hard_rad: list[list[float]]
    margin_deg: float
    analysed_s: float
    current: dict[str, Any] | None = Field(
        description='the subject\'s newest safety limits: {"id", "version", "limits"}, or null (the defaults apply)'
    )
    plot: dict[str, list[float | None]] = Field(description='{"t_s", "wfe_deg", "rud_deg"}: y, decimated')


@router.get("/{run_id}/rom", response_model=RomProposal, responses=errors(404, 409))
def rom(
    run_id: PathId,
    request: Request,
    db: DbSession,
    _: Viewer,
    margin_deg: Annotated[float, Query(ge=0.0, le=20.0, description="hard limits this far outside the observed range")] = 5.0,
) -> dict[str, Any]:
    """The range-of-motion test's proposal (server.rom) from a run with the exoskeleton
    transparent (controller transparent or off) in which the subject moved slowly through their
    comfortable range: soft limits at the observed range, hard limits a margin outside it, with
    the subject's limits in force now. Accept it (adjusted) with ``POST /safety-limits``."""
    run = run_row(db, run_id)
    _same_layout(run)
    kind = controller_kind(run)
    if kind not in ROM_CONTROLLERS:
        raise HTTPException(
            409,
            f"run {run_id} ran the controller {kind}: a ROM test is a run with the exoskeleton transparent (controller"
            " transparent or off), where the subject's own motion sets the range",
        )
    if not RunState(run.state).final:
        raise HTTPException(409, f"run {run_id} is {run.state}: the proposal is made once it has ended")
    try:
        out = propose_rom(run_series(request.app.state.db, run_id), margin_deg)
    except RomError as err:
        raise HTTPException(409, f"run {run_id}: {err}") from None
    ses = db.get(LabSession, run.session_id)
    assert ses is not None
    cur = db.exec(
        select(SafetyLimitsSet).where(SafetyLimitsSet.subject_id == ses.subject_id).order_by(col(SafetyLimitsSet.version).desc())
    ).first()
    current = None if cur is None else {"id": cur.id, "version": cur.version, "limits": cur.limits}
    return {"run_id": run_id, "subject_id": ses.subject_id, "controller": kind, "current": current, **out}


@router.get(
    "/{run_id}/export",
    response_model=None,
    responses={
        **errors(404, 409),
        200: {
            "content": {"text/csv": {}, "application/vnd.apache.parquet": {}, "application/x-matlab-data": {}},
            "description": "every sample",
        },
    },
)
def export(
    run_id: PathId,
    request: Request,
    db: DbSession,
    who: Viewer,
    format: Annotated[str, Query(pattern="^(csv|parquet|mat)$")] = "csv",
) -> StreamingResponse:
    """Every sample of the run: CSV (one header line, one line per sample), Parquet (one
    float64 column per channel element, the same names; a row group per EXPORT_ROW_GROUP
    samples) or a MATLAB MAT-file (one variable per channel with ``units`` and ``run``;
    server.mat_export), streamed in bounded memory (Parquet and MAT through a temporary file)."""
    run = run_row(db, run_id)
    _same_layout(run)
    if format == "mat":
        shown = RunPublic.model_validate(_as_shown(db, run, who)).model_dump(mode="json")
        return StreamingResponse(
            file_blocks(lambda f: write_run_mat(f, shown, streamed_chunks(request.app.state.db, run_id))),
            media_type="application/x-matlab-data",
            headers={"Content-Disposition": f'attachment; filename="run-{run_id}.mat"'},
        )
    if format == "parquet":
        return StreamingResponse(
            file_blocks(lambda f: write_parquet(f, streamed_chunks(request.app.state.db, run_id))),
            media_type="application/vnd.apache.parquet",
            headers={"Content-Disposition": f'attachment; filename="run-{run_id}.parquet"'},
        )

    def lines() -> Iterator[str]:
        yield ",".join(TELEMETRY.column_names()) + "\n"
        for rows in streamed_chunks(request.app.state.db, run_id):
            buf = io.StringIO()
            np.savetxt(buf, rows, delimiter=",", fmt="%.9g")
            yield buf.getvalue()

    return StreamingResponse(
        lines(), media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"'}
    )
