"""The lab service: ``create_app(Settings(...))`` (an app factory, no import-time state).

The lifespan owns the database engine, the run supervisor (and through it the engine worker and
the database writer); every write request is recorded in the audit log. OpenAPI at /docs.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import secrets
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

from fastapi import FastAPI, Query, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import SQLAlchemyError
from sqlmodel import Session

from db.engine import init_db, make_engine
from db.models import AuditLog
from server.auth import PrincipalCache, bootstrap_admin, lookup, lookup_token_id
from server.errors import AUTH_ERRORS, validation_error_response
from server.estop_relay import EstopRelay
from server.guard import THROTTLE_FAILURES, FailedAuth, Guard, default_allowed_hosts
from server.passwords import Passwords
from server.protocols import ProtocolExecutor
from server.routers import (
    actuator_checks,
    auth,
    checklists,
    estop_relay,
    me,
    protocols,
    reports,
    runs,
    scales,
    scenarios,
    sessions,
    sets,
    studies,
    subjects,
    tokens,
    users,
    viewer,
)
from server.routers.auth import ACCOUNT_FAILURES, ACCOUNT_WINDOW_S
from server.routers.viewer import VIEWER_TICKET_TTL_S
from server.selftests import SelfTestRunner
from server.sockets import TOKEN_RECHECK_S, PrincipalWatch
from server.studies import StudyRunner
from server.supervisor import RunSupervisor, SupervisorError, default_worker_factory
from server.tickets import Tickets
from server.viewer import LiveViewer
from tawe_engine.telemetry import TELEMETRY

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
log = logging.getLogger(__name__)

__all__ = ["Settings", "create_app"]


@dataclass
class Settings:
    db_url: str = "sqlite:///tawe.db"
    mode: str = "sim"
    ports: tuple[str, str] | None = None  # hardware mode: (servo bus, sensor board)
    viewer: bool = False  # the viser 3D view, reached through the service at /viewer/ (server.routers.viewer)
    viewer_port: int = 0  # the loopback port viser binds privately (0: a free one)
    admin_token: str | None = None
    worker_factory: Callable[[dict[str, Any]], Any] = field(default=default_worker_factory)
    on_admin_token: Callable[[str], None] | None = None  # called once with a generated admin token
    # the E-STOP relay (server.estop_relay) beside the service at host:port, whose pages it serves
    estop_relay: bool = False
    host: str = "127.0.0.1"
    port: int = 8000
    # the Host names the service answers to (server.guard; default: the loopback names and --host)
    allowed_hosts: tuple[str, ...] | None = None
    token_days: float = 90.0  # how long a token issued through POST /tokens is valid by default
    session_hours: float = 12.0  # how long a sign-in with a password lasts (server.routers.auth)
    auth_failures_allowed: int = THROTTLE_FAILURES  # refused tokens per address and minute before 429 (server.guard)
    studies_dir: str = "results/studies"  # where the studies the service runs write (server.studies)

    def __post_init__(self) -> None:
        for k in ("session_hours", "token_days"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a positive number, not {v!r}")

    @classmethod
    def from_env(cls, **over: Any) -> Settings:
        s = cls(db_url=os.environ.get("TAWE_DB_URL", cls.db_url), admin_token=os.environ.get("TAWE_ADMIN_TOKEN") or None)
        return replace(s, **{k: v for k, v in over.items() if v is not None})  # checked again


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # the engine's heartbeat thread lives in this process: hand the interpreter lock over
        # every 1 ms (default 5 ms) so that busy request threads cannot hold it off for long
        sys.setswitchinterval(0.001)
        db = make_engine(settings.db_url)
        init_db(db)
        tok = bootstrap_admin(db, settings.admin_token)
        if tok is not None and settings.on_admin_token is not None:
            settings.on_admin_token(tok)
        app.state.db = db
        app.state.principals = PrincipalCache()  # cleared by /tokens, /users, /auth and /me on every change
        app.state.passwords = Passwords()  # Argon2id, at most two hashes at once (server.passwords)
        app.state.account_failures = FailedAuth(ACCOUNT_FAILURES, ACCOUNT_WINDOW_S)
        app.state.settings = settings
        app.state.estop_relay = relay = _start_relay(settings, db, lambda: app.state.supervisor, lambda: app.state.principals)
        app.state.supervisor = sup = RunSupervisor(db, settings.worker_factory, None if relay is None else relay.engine)
        app.state.protocols = ProtocolExecutor(db, sup, mode=settings.mode)  # after the supervisor's reconciliation
        app.state.replays = []  # replay processes (server.replays); they end by themselves
        app.state.studies = StudyRunner(db, settings.studies_dir)  # a study left running is interrupted
        # a self-test left running is an error; in hardware mode it runs on the service's ports
        app.state.selftests = SelfTestRunner(db, settings.db_url, sup, settings.ports if settings.mode == "hardware" else None)
        app.state.viewer = None
        app.state.viewer_tickets = Tickets(secrets.token_bytes(32), VIEWER_TICKET_TTL_S)
        app.state.viewer_sockets = 0
        if settings.viewer:
            app.state.viewer = LiveViewer(sup.latest_for_view, port=settings.viewer_port)
            app.state.viewer.start()
        try:
            yield
        finally:
            if app.state.viewer is not None:
                app.state.viewer.stop()
            await asyncio.to_thread(app.state.protocols.shutdown)  # a protocol left running is interrupted at the next start
            await asyncio.to_thread(app.state.supervisor.shutdown)
            await asyncio.to_thread(app.state.studies.shutdown)
            await asyncio.to_thread(app.state.selftests.shutdown)
            for p in app.state.replays:  # a replay cut short is failed at the next start
                if p.is_alive():
                    p.terminate()
            if relay is not None:
                relay.stop()
            db.dispose()

    # API docs from the vendored Swagger UI (web/docs.html), not FastAPI's CDN page
    app = FastAPI(title="TAWE Lab", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.add_exception_handler(RequestValidationError, validation_error_response)
    routers = (
        subjects,
        sessions,
        checklists,
        actuator_checks,
        scales,
        reports,
        sets,
        runs,
        protocols,
        studies,
        estop_relay,
        users,
        tokens,
        me,
        scenarios,
        viewer,
    )
    for r in routers:
        app.include_router(r.router, responses=AUTH_ERRORS)  # every route of these needs a token
    app.include_router(auth.router)  # sign-in and its status need none
    # the dashboard (web/, no CDN: everything it loads is served from here)
    app.mount("/ui", StaticFiles(directory=WEB_DIR, html=True), name="ui")

    @app.get("/", include_in_schema=False)
    def root() -> RedirectResponse:
        return RedirectResponse("/ui/")

    @app.get("/docs", include_in_schema=False)
    def docs() -> RedirectResponse:
        return RedirectResponse("/ui/docs.html")

    @app.middleware("http")
    async def audit(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        request.state.received_epoch = time.time()  # the e-stop route reports it (latency breakdown)
        response = await call_next(request)
        if request.method in ("POST", "PUT", "PATCH", "DELETE"):
            who = getattr(request.state, "principal", None)
            entry = AuditLog(
                user=who.name if who else "-",
                method=request.method,
                path=request.url.path,
                status=response.status_code,
                detail=getattr(request.state, "audit_detail", ""),  # what a route says it did (never a secret)
            )
            try:
                await asyncio.to_thread(_store, request.app.state.db, entry)
            except SQLAlchemyError:  # the request's own outcome stands (an e-stop stays a 200)
                log.exception("the audit log could not be written: %s %s", request.method, request.url.path)
        return response

    @app.get("/health", tags=["service"])
    def health(request: Request) -> dict[str, Any]:
        sup: RunSupervisor = request.app.state.supervisor
        act = sup.active
        return {
            "status": "ok",
            "mode": settings.mode,
            "active_run": None if act is None or act.sm.state.final else {"id": act.run_id, "state": act.sm.state.value},
            "engine_alive": bool(act is not None and act.worker.alive),
            # how the newest engine worker is scheduled (SCHED_FIFO where permitted; its
            # warnings say what was not): {scheduler, priority, niceness, cpus, memory_locked, warnings}
            "engine_scheduling": sup.scheduling,
            "estop_latched": sup.latched,  # {"run_id", "reason"} until an admin clears it
            "telemetry_layout": TELEMETRY.signature,
            "viewer": app.state.viewer is not None,  # the 3D view at /viewer/ (GET /viewer-ticket)
            "estop_relay": app.state.estop_relay is not None and app.state.estop_relay.url() is not None,
        }

    @app.get("/devices", tags=["service"])
    def devices() -> dict[str, Any]:
        if settings.mode == "sim":
            return {
                "mode": "sim",
                "devices": [{"name": "simulated TAWE plant", "kind": "sim", "servos": 2, "encoders": 6, "imu": 1}],
            }
        servo, board = settings.ports or ("?", "?")
        return {
            "mode": settings.mode,
            "devices": [
                {"name": "servo bus (2 × XM430, Dynamixel Protocol 2.0)", "kind": "servos", "port": servo},
                {"name": "sensor board (6 encoders + IMU, 250 Hz)", "kind": "sensors", "port": board},
            ],
        }

    @app.websocket("/ws/runs/{run_id}/telemetry")
    async def telemetry(
        ws: WebSocket,
        run_id: int,
        hz: Annotated[float, Query(ge=0.5, le=250.0, allow_inf_nan=False, description="frames per second")] = 30.0,
    ) -> None:
        """Decimated live telemetry: the newest frame at ``hz`` (0.5-250). Authenticate with the
        first message {"token": ...}. A slow client only misses frames. A token revoked (or its
        user changed) while the socket is open closes it (4401) within TOKEN_RECHECK_S."""
        await ws.accept()
        try:
            hello = await asyncio.wait_for(ws.receive_json(), timeout=5.0)
        except (TimeoutError, WebSocketDisconnect, ValueError):
            await ws.close(code=4401)
            return
        token = str(hello.get("token", "")) if isinstance(hello, dict) else ""
        db = ws.app.state.db
        who = await asyncio.to_thread(lookup, db, token) if token else None
        if who is None:
            await ws.close(code=4401)
            return
        watch = PrincipalWatch(ws.app.state.principals, lambda: lookup(db, token), who)
        period = 1.0 / hz
        sup: RunSupervisor = ws.app.state.supervisor
        names = [c.name for c in TELEMETRY.channels]
        reader = sup.telemetry_reader(run_id)
        if reader is None:
            await ws.send_json({"run_id": run_id, "active": False})
            await ws.close()
            return
        next_frame = time.monotonic()
        try:
            while True:
                if await watch.current() is None:  # revoked, a user changed, or expired
                    await ws.close(code=4401, reason="token revoked or expired")
                    return
                if not sup.is_live(run_id):  # the run ended
                    await ws.send_json({"run_id": run_id, "active": False})
                    await ws.close()
                    return
                now = time.monotonic()
                if now >= next_frame:
                    next_frame = max(next_frame + period, now)
                    rows, _ = reader.read()
                    if rows.shape[0]:  # the newest frame only: a slow client skips frames
                        await ws.send_text(_frame_json(run_id, rows[-1], names, sup.live_tremor(run_id)))
                await asyncio.sleep(min(period, TOKEN_RECHECK_S, max(0.0, next_frame - time.monotonic())))
        except WebSocketDisconnect:
            return

    def csp_sources(hostname: str) -> dict[str, str]:
        """What the dashboard at ``hostname`` loads from elsewhere: the relay's socket, the 3D view."""
        out: dict[str, str] = {}
        relay = getattr(app.state, "estop_relay", None)
        url = relay.url(hostname) if relay is not None else None
        if url:
            out["connect-src"] = url.rstrip("/")
        if settings.viewer:
            out["frame-src"] = "'self'"  # the 3D view at /viewer/
        return out

    app.state.failed_auth = failed = FailedAuth(limit=settings.auth_failures_allowed)
    app.add_middleware(
        Guard,  # outermost: before the audit log, any route and any body
        allowed_hosts=settings.allowed_hosts or default_allowed_hosts(settings.host),
        db=lambda: app.state.db,
        principals=lambda: app.state.principals,
        failed=failed,
        csp_sources=csp_sources,
    )
    return app


def _frame_json(run_id: int, row: Any, names: list[str], band: Any = None) -> str:
    """One telemetry frame as JSON, {channel: value or list}, NaN as null — built with one
    json.dumps of plain lists (cheap: the service process also carries the engine's heartbeat).
    ``band``: the supervisor's live tremor (RunSupervisor.live_tremor), sent as
    ``tremor_band_power_rad2`` and ``tremor_peak_hz`` (of y) and ``true_tremor_band_power_rad2``
    and ``true_tremor_peak_hz`` (simulation)."""
    vals = row.tolist()
    frame = {}
    for n in names:
        sl = TELEMETRY.slices[n]
        v = vals[sl.start : sl.stop]
        frame[n] = v[0] if len(v) == 1 else v
    if band is not None:
        b = band.tolist()
        frame["tremor_band_power_rad2"], frame["true_tremor_band_power_rad2"] = b[:2], b[2:4]
        frame["tremor_peak_hz"], frame["true_tremor_peak_hz"] = b[4:6], b[6:8]
    return json.dumps({"run_id": run_id, "active": True, "frame": frame}, allow_nan=True).replace("NaN", "null")


def _store(db: Any, entry: AuditLog) -> None:
    with Session(db) as s:
        s.add(entry)
        s.commit()


def service_origins(host: str, port: int) -> tuple[str, ...] | None:
    """The origins of the service's own pages: a loopback host under each of its names, the
    host itself, or None (not checked) for a service bound to every address."""
    if host in ("0.0.0.0", "::", ""):
        return None
    loopback = ("127.0.0.1", "localhost", "[::1]")
    hosts = loopback if host in (*loopback, "::1") else (f"[{host}]" if ":" in host else host,)
    return tuple(f"http://{h}:{port}" for h in hosts)


def _start_relay(
    settings: Settings, db: Any, supervisor: Callable[[], RunSupervisor], principals: Callable[[], PrincipalCache]
) -> EstopRelay | None:
    """The E-STOP relay on the service's host, when the settings ask for it. Its e-stops end the
    run here (aborted, latched, audited) on the relay's receiving thread; the engine is safe
    already."""
    if not settings.estop_relay:
        return None

    def relayed(msg: dict[str, Any]) -> None:
        sup, rid, by = supervisor(), int(msg["run_id"]), str(msg["by"])
        status = 200
        try:
            sup.estop(rid, by=by, reason=str(msg.get("reason", "")))  # the audit log says it came this way
        except SupervisorError:
            status = 409  # another run is live by now: its own e-stop or trip ends it
        finally:
            _store(db, AuditLog(user=by, method="WS", path=f"/estop-relay (run {rid})", status=status))

    relay = EstopRelay(
        settings.host,
        service_origins(settings.host, settings.port),
        relayed,
        token_live=lambda tid: lookup_token_id(db, tid),
        generation=lambda: principals().generation,
    )
    relay.start()
    return relay
