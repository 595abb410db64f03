"""The E-STOP relay: a small process at real-time priority that takes the dashboard's E-STOP
and stops the engine, so that load on the service cannot delay it (issue #19).

Path of an E-STOP with the relay::

    key press ─ WebSocket frame ─► relay (SCHED_FIFO, engine − 5) ─ SIGUSR1 ─► engine worker
                                     │                                  (trips on its next cycle)
                                     └─ pipe ─► service: the run ended aborted, the latch, the audit

The service (niceness 0, one interpreter lock shared by every request) stays on the path only
for the record: the page also sends ``POST /runs/{id}/estop``, which is idempotent, and the relay
tells the service itself, so a closed tab still ends the run. Where the relay is not running (no
real-time permission changes nothing but its priority; only a service started without it),
the REST request alone does all of it, as before.

- **Who may connect.** A browser gets a ticket from ``GET /estop-relay`` (operators and admins):
  ``<expiry>.<token id>:<name>.<HMAC-SHA256>`` (server.tickets) under a secret that exists only in this service and its relay,
  valid for :data:`TICKET_TTL_S`; the WebSocket handshake carries it as ``?ticket=``. An
  ``Origin`` header, when present, must be one of the service's own origins (not checked for a
  service bound to every address, where the ticket alone decides). It listens on the service's
  host, on a port of its own (any free one unless given). At most
  :data:`MAX_CONNECTIONS` sockets; frames of at most 512 bytes.
- **What it stops.** The engine the service says is live (``engine(run_id, pid)``), through a
  pidfd (``pidfd_send_signal``: a pid reused after the worker ended can never be hit). An E-STOP
  stops the device whatever run the page shows; the answer says which run that was.
- **Messages.** Page → relay ``{"estop": run_id | null, "reason": str}``; relay → page
  ``{"ok": true, "run_id", "received_epoch_ms", "sent_epoch_ms"}`` or ``{"ok": false, "error"}``.
  Relay → service (pipe) ``("listening", port)``, ``("estop", {...the same, "by", "reason"})``,
  ``("opened", token_id)``, ``("closed", token_id)``; service → relay ``("engine", run_id, pid)``,
  ``("revoke", token_id, None)``, ``("stop", None, None)``.
- **Revocation.** The service watches the tokens of the relay's open sockets: when a token is
  revoked, its user changed or it expired (the token cache's generation moved, or an expiry
  passed), it checks them within ``TOKEN_RECHECK_S`` and tells the relay to close the sockets of
  each dead one (4401), as the service's own sockets do.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import socket
import threading
import time
from collections.abc import Callable
from datetime import datetime
from multiprocessing.connection import Connection
from typing import Any
from urllib.parse import parse_qs, urlsplit

from db.models import utcnow
from server.auth import Principal
from server.sockets import TOKEN_RECHECK_S
from server.tickets import Tickets
from tawe_engine.runtime.processes import process_context
from tawe_engine.runtime.scheduling import DEFAULT_RT_PRIORITY, apply_scheduling, raise_priority
from tawe_engine.runtime.worker import ESTOP_SIGNAL

__all__ = ["ESTOP_RELAY_PRIORITY", "MAX_CONNECTIONS", "TICKET_TTL_S", "EstopRelay"]

log = logging.getLogger(__name__)
ESTOP_RELAY_PRIORITY = DEFAULT_RT_PRIORITY - 5  # below the engine's loop, above the heartbeat relay (70)
TICKET_TTL_S = 60.0
MAX_CONNECTIONS = 16
MAX_FRAME_BYTES = 512


class EstopRelay:
    """Service-side handle of the relay process (module docstring)."""

    def __init__(
        self,
        host: str,
        origins: tuple[str, ...] | None,
        on_estop: Callable[[dict[str, Any]], None],
        *,
        port: int = 0,
        rt_priority: int | None = ESTOP_RELAY_PRIORITY,
        token_live: Callable[[int], Principal | None] | None = None,
        generation: Callable[[], int] | None = None,
    ) -> None:
        """``origins``: the service's own (``http://127.0.0.1:8000`` ...; None: not checked, the
        ticket still is); ``port`` 0: any free port on ``host``; ``on_estop`` runs on a thread of
        this process for every relayed E-STOP. ``token_live(token_id)`` → the token's principal or
        None, and ``generation()`` (the token cache's, server.auth.PrincipalCache): with both, the
        sockets of a token that is revoked or expires are closed."""
        self.host, self.origins, self.on_estop = host, origins, on_estop
        self.port, self.rt_priority = port, rt_priority
        self.token_live, self.generation = token_live, generation
        self.tickets = Tickets(secrets.token_bytes(32), TICKET_TTL_S)
        self.process: Any = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._open: dict[int, int] = {}  # token id → open sockets (the relay says)
        self._open_lock = threading.Lock()
        self._stopping = threading.Event()

    def ticket(self, who: Principal) -> str:
        """A ticket for ``who``'s token (its sockets close when that token dies)."""
        return self.tickets.mint(f"{who.token_id}:{who.name}")

    def open_tokens(self) -> dict[int, int]:
        with self._open_lock:
            return dict(self._open)

    def url(self, hostname: str | None = None) -> str | None:
        """The relay's WebSocket URL as seen from a client that reached the service at
        ``hostname`` (default: the relay's own host); None when the relay is not running."""
        if self.process is None or not self.process.is_alive():
            return None
        host = hostname or self.host
        return f"ws://{f'[{host}]' if ':' in host else host}:{self.port}/"

    def start(self, timeout_s: float = 30.0) -> None:
        ctx = process_context("server.estop_relay")
        mine, theirs = ctx.Pipe(duplex=True)
        args = (theirs, self.host, self.port, self.tickets.secret, self.origins, self.rt_priority)
        self.process = ctx.Process(target=_relay_main, args=args, daemon=True, name="tawe-estop-relay")
        self.process.start()
        theirs.close()
        if not mine.poll(timeout_s):
            self.process.kill()
            raise RuntimeError(f"the E-STOP relay did not start within {timeout_s} s")
        kind, value = mine.recv()
        if kind != "listening":
            self.process.join(5.0)
            raise RuntimeError(f"the E-STOP relay failed to start: {value}")
        self.port = int(value)
        self._conn = mine
        self._thread = threading.Thread(target=self._receive, name="tawe-estop-relay-rx", daemon=True)
        self._thread.start()
        if self.token_live is not None and self.generation is not None:
            threading.Thread(target=self._watch_tokens, name="tawe-estop-relay-tokens", daemon=True).start()

    def engine(self, run_id: int | None, pid: int | None) -> None:
        """The engine worker the relay stops from now on (None, None: no live engine)."""
        self._send(("engine", run_id, pid))

    def revoke(self, token_id: int) -> None:
        """Close every relay socket of ``token_id`` (4401)."""
        self._send(("revoke", token_id, None))

    def stop(self) -> None:
        self._stopping.set()
        self._send(("stop", None, None))
        if self.process is not None:
            self.process.join(5.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _send(self, msg: tuple[Any, ...]) -> None:
        with self._lock:
            if self._conn is None:
                return
            try:
                self._conn.send(msg)
            except (BrokenPipeError, OSError):
                pass

    def _receive(self) -> None:
        conn = self._conn
        while conn is not None:
            try:
                kind, value = conn.recv()
            except (EOFError, OSError):
                return
            if kind == "estop":
                try:
                    self.on_estop(value)
                except Exception:  # the engine is safe regardless; say what failed to be recorded
                    log.exception("recording the E-STOP relay's e-stop %s failed", value)
            elif kind in ("opened", "closed"):
                with self._open_lock:
                    n = self._open.get(value, 0) + (1 if kind == "opened" else -1)
                    if n > 0:
                        self._open[value] = n
                    else:
                        self._open.pop(value, None)

    def _watch_tokens(self) -> None:
        """Every TOKEN_RECHECK_S: when the token cache moved or a known expiry passed, look up the
        open sockets' tokens and have the relay close those of dead ones."""
        assert self.token_live is not None and self.generation is not None
        seen_generation = -1
        seen: set[int] = set()
        expiries: dict[int, datetime | None] = {}
        while not self._stopping.wait(TOKEN_RECHECK_S):
            open_ids = set(self.open_tokens())
            now = utcnow()
            gen = self.generation()
            due = gen != seen_generation or open_ids - seen or any(e is not None and e <= now for e in expiries.values())
            if not due:
                continue
            seen_generation, seen = gen, open_ids
            expiries = {}
            for tid in open_ids:
                try:
                    who = self.token_live(tid)
                except Exception:  # the database is down: keep the socket (it can only stop the device)
                    log.exception("checking the E-STOP relay socket's token %d failed", tid)
                    continue
                if who is None:
                    self.revoke(tid)
                else:
                    expiries[tid] = who.expires_at


# --------------------------------------------------------------------------- the relay process


class _Target:
    """The live engine: its run id and a pidfd (None when no engine is live)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.run_id: int | None = None
        self.pidfd: int | None = None

    def set(self, run_id: int | None, pid: int | None) -> None:
        fd = None
        if pid is not None:
            try:
                fd = os.pidfd_open(pid)
            except OSError:
                fd = None  # already gone: nothing to stop
        with self.lock:
            old, self.pidfd, self.run_id = self.pidfd, fd, run_id if fd is not None else None
        if old is not None:
            os.close(old)

    def stop_engine(self) -> int | None:
        """Signal the engine (it trips on its next cycle); its run id, None when none is live."""
        with self.lock:
            if self.pidfd is None:
                return None
            try:
                signal.pidfd_send_signal(self.pidfd, ESTOP_SIGNAL)
            except ProcessLookupError:
                return None  # it has ended: no torque from it
            return self.run_id


def _relay_main(
    conn: Connection, host: str, port: int, secret: bytes, origins: tuple[str, ...] | None, rt_priority: int | None
) -> None:
    from websockets.sync.server import ServerConnection, serve

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C for the service: the service's end ends this
    # first, so that every thread (the server's, one per connection) inherits it
    if rt_priority is None or not apply_scheduling(fifo_priority=rt_priority).realtime:
        raise_priority(-10)
    tickets = Tickets(secret, TICKET_TTL_S)
    target = _Target()
    send_lock = threading.Lock()
    count_lock = threading.Lock()
    open_sockets = [0]

    def to_service(msg: tuple[Any, ...]) -> None:
        with send_lock:
            try:
                conn.send(msg)
            except (BrokenPipeError, OSError):
                pass

    def who_of(path: str) -> str | None:
        return tickets.verify(parse_qs(urlsplit(path).query).get("ticket", [""])[0])

    by_token: dict[int, set[ServerConnection]] = {}

    def check(ws: ServerConnection, request: Any) -> Any:
        origin = request.headers.get("Origin")  # the service's pages, or a client that sends none
        if origins is not None and origin is not None and origin not in origins:
            return ws.respond(403, "Forbidden\n")
        if who_of(request.path) is None:
            return ws.respond(401, "Unauthorized\n")
        if open_sockets[0] >= MAX_CONNECTIONS:
            return ws.respond(503, "Service Unavailable\n")
        return None

    def handle(ws: ServerConnection) -> None:
        subject = (who_of(ws.request.path) if ws.request is not None else None) or "?"
        tid_s, sep, name = subject.partition(":")
        token_id, who = (int(tid_s), name) if sep and tid_s.isdigit() else (None, subject)
        with count_lock:
            open_sockets[0] += 1
            if token_id is not None:
                by_token.setdefault(token_id, set()).add(ws)
        if token_id is not None:
            to_service(("opened", token_id))
        try:
            for frame in ws:
                received = time.time()
                try:
                    msg = json.loads(frame)
                    asked = msg.get("estop")
                    reason = str(msg.get("reason", ""))[:200]
                    if asked is not None and not isinstance(asked, int):
                        raise ValueError("estop must be a run id or null")
                except (ValueError, AttributeError) as err:
                    ws.send(json.dumps({"ok": False, "error": f"bad message: {err}"}))
                    continue
                run_id = target.stop_engine()
                sent = time.time()
                if run_id is None:
                    ws.send(json.dumps({"ok": False, "error": "no engine is running"}))
                    continue
                out = {"run_id": run_id, "received_epoch_ms": received * 1e3, "sent_epoch_ms": sent * 1e3}
                ws.send(json.dumps({"ok": True, **out}))
                to_service(("estop", {**out, "by": who, "reason": reason, "asked_run_id": asked}))
        finally:
            with count_lock:
                open_sockets[0] -= 1
                if token_id is not None:
                    by_token.get(token_id, set()).discard(ws)
                    if not by_token.get(token_id):
                        by_token.pop(token_id, None)
            if token_id is not None:
                to_service(("closed", token_id))

    try:
        sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
        server = serve(
            handle,
            sock=sock,
            process_request=check,
            max_size=MAX_FRAME_BYTES,
            compression=None,
            server_header=None,
        )
    except Exception as err:  # the service must learn why
        to_service(("error", f"{type(err).__name__}: {err}"))
        return
    threading.Thread(target=server.serve_forever, name="tawe-estop-relay-ws", daemon=True).start()
    to_service(("listening", sock.getsockname()[1]))
    try:
        while True:
            try:
                kind, run_id, pid = conn.recv()
            except (EOFError, OSError):
                break  # the service is gone
            if kind == "stop":
                break
            if kind == "engine":
                target.set(run_id, pid)
            elif kind == "revoke":  # run_id carries the token id
                with count_lock:
                    doomed = list(by_token.get(run_id, ()))
                for ws in doomed:
                    ws.close(4401, "token revoked or expired")
    finally:
        server.shutdown()
        target.set(None, None)
