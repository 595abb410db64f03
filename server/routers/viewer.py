"""The 3D view behind the service (issue #21): viser (server.viewer) listens on a private loopback
port; browsers reach it only here.

- ``GET /viewer-ticket`` (any role, bearer token): ``{"url": "/viewer/<ticket>/", ...}``. The
  ticket is an HMAC over the caller's token id, valid for :data:`VIEWER_TICKET_TTL_S`; it goes in
  the path because viser's page opens its WebSocket at its own URL, without the query.
- ``GET /viewer/<ticket>/``: viser's page (one file from the pinned package), ``no-store``, with a
  policy of its own: viser's bundle unpacks itself (an inline loader, blob workers) but loads
  nothing from elsewhere and may only be framed by the service's own pages. Its one inline
  script (the loader) is allowed by its SHA-256, not by 'unsafe-inline'; no 'unsafe-eval'.
- ``WS /viewer/<ticket>``: a proxy to viser. The Origin is the service's (server.guard), the
  ticket's token must still be live, at most :data:`~server.viewer.MAX_CLIENTS` sockets at once,
  a browser's message at most :data:`MAX_CLIENT_MESSAGE_BYTES` (viser's own are camera moves and
  GUI values of a few hundred bytes), and only the kinds in :data:`CLIENT_MESSAGES` reach viser:
  the camera and this browser's own toggles. The rest is dropped, among them viser's share-URL
  request, which would open a public tunnel to the view, and its file uploads. A token revoked or
  expired while the view is open closes it within ``TOKEN_RECHECK_S``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import re
from functools import cache
from pathlib import Path
from typing import Any

import msgspec
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse
from pydantic import BaseModel
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

from server.auth import Principal, lookup_token_id
from server.deps import Viewer
from server.sockets import TOKEN_RECHECK_S, PrincipalWatch
from server.tickets import Tickets
from server.viewer import MAX_CLIENTS

__all__ = ["CLIENT_MESSAGES", "MAX_CLIENT_MESSAGE_BYTES", "VIEWER_TICKET_TTL_S", "router", "viewer_csp"]

router = APIRouter(tags=["3D view"])

VIEWER_TICKET_TTL_S = 120.0
MAX_CLIENT_MESSAGE_BYTES = 64 * 1024
MAX_SERVER_MESSAGE_BYTES = 64 * 1024 * 1024  # viser's scene messages (meshes) to the browser
CLIENT_MESSAGES = frozenset({"ViewerCameraMessage", "GuiUpdateMessage"})


def viewer_csp(script_hashes: tuple[str, ...]) -> str:
    """The 3D view page's policy: its own inline loader by hash, the code it unpacks (blob:
    scripts and workers, WebAssembly), nothing from elsewhere, framed only by the service."""
    scripts = " ".join(f"'sha256-{h}'" for h in script_hashes)
    return "; ".join(
        (
            "default-src 'self'",
            f"script-src 'self' {scripts} 'strict-dynamic' 'wasm-unsafe-eval' blob:",
            "worker-src 'self' blob:",
            "style-src 'self' 'unsafe-inline'",
            "img-src 'self' data: blob:",
            "font-src 'self' data:",
            "connect-src 'self' data: blob:",
            "object-src 'none'",
            "base-uri 'none'",
            "form-action 'none'",
            "frame-ancestors 'self'",
        )
    )


class ViewerTicket(BaseModel):
    url: str | None  # where the 3D view opens (an iframe's src); None: the service runs without one
    expires_in_s: float | None  # the page and its socket must open within this


def _tickets(request: Request | WebSocket) -> Tickets:
    t: Tickets = request.app.state.viewer_tickets
    return t


def _caller(conn: Request | WebSocket, ticket: str) -> Principal | None:
    """The principal whose live token the ticket names, or None (forged, expired, revoked)."""
    subject = _tickets(conn).verify(ticket)
    if subject is None or not subject.isdigit():
        return None
    return lookup_token_id(conn.app.state.db, int(subject))


@cache
def _viser_page() -> tuple[bytes, str]:
    """viser's page (one file of the pinned package) and its policy, read once."""
    import viser

    page = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()
    inline = re.findall(rb"<script[^>]*>(.*?)</script>", page, re.S)
    return page, viewer_csp(tuple(base64.b64encode(hashlib.sha256(b).digest()).decode() for b in inline if b.strip()))


@router.get("/viewer-ticket", response_model=ViewerTicket)
def viewer_ticket(request: Request, who: Viewer) -> ViewerTicket:
    """A ticket to open the 3D view (every role: it shows, it commands nothing)."""
    if request.app.state.viewer is None:
        return ViewerTicket(url=None, expires_in_s=None)
    return ViewerTicket(url=f"/viewer/{_tickets(request).mint(str(who.token_id))}/", expires_in_s=VIEWER_TICKET_TTL_S)


@router.get("/viewer/{ticket}/", include_in_schema=False)
def viewer_page(ticket: str, request: Request) -> HTMLResponse:
    if request.app.state.viewer is None:
        raise HTTPException(404, "the service runs without the 3D view")
    if _caller(request, ticket) is None:
        request.app.state.failed_auth.add((request.client or ("?", 0))[0])
        raise HTTPException(
            401, "the 3D view's ticket is unknown, expired or its token revoked: open it again from the dashboard"
        )
    page, csp = _viser_page()
    headers = {"Cache-Control": "no-store", "Content-Security-Policy": csp, "X-Frame-Options": "SAMEORIGIN"}
    return HTMLResponse(page, headers=headers)


@router.websocket("/viewer/{ticket}")
async def viewer_socket(ws: WebSocket, ticket: str) -> None:
    state = ws.app.state
    viewer = state.viewer
    who = await asyncio.to_thread(_caller, ws, ticket) if viewer is not None else None
    if who is None:
        await ws.close(code=4401, reason="ticket unknown, expired or revoked")
        return
    if state.viewer_sockets >= MAX_CLIENTS:
        await ws.close(code=1013, reason=f"the 3D view has {MAX_CLIENTS} browsers already")
        return
    proto = next((p for p in ws.scope.get("subprotocols", []) if p.startswith("viser-v")), None)
    if proto is None:
        await ws.close(code=4400, reason="not a viser client")
        return
    state.viewer_sockets += 1
    try:
        async with websockets.connect(
            f"ws://127.0.0.1:{viewer.port}",
            subprotocols=[Subprotocol(proto)],
            max_size=MAX_SERVER_MESSAGE_BYTES,
            compression=None,
            open_timeout=5.0,
        ) as backend:
            await ws.accept(subprotocol=proto)
            watch = PrincipalWatch(state.principals, lambda: lookup_token_id(state.db, who.token_id), who)
            await _relay(ws, backend, watch)
    except (OSError, websockets.InvalidHandshake, TimeoutError):
        await ws.close(code=1011, reason="the 3D view is not answering")
    finally:
        state.viewer_sockets -= 1


def _kind(data: bytes | str) -> str | None:
    """The ``type`` of a viser client message (a msgpack map), or None when it is not one."""
    try:
        msg = msgspec.msgpack.decode(data.encode() if isinstance(data, str) else data)
    except msgspec.DecodeError:
        return None
    kind = msg.get("type") if isinstance(msg, dict) else None
    return kind if isinstance(kind, str) else None


async def _relay(ws: WebSocket, backend: ClientConnection, watch: PrincipalWatch) -> None:
    """Pump both ways until either side closes, a message is too large or the token is gone."""

    async def upstream() -> tuple[int, str]:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return 1000, ""
            data: Any = msg.get("bytes") if msg.get("bytes") is not None else msg.get("text")
            if data is None:
                continue
            if len(data) > MAX_CLIENT_MESSAGE_BYTES:
                return 1009, f"a message to the 3D view is limited to {MAX_CLIENT_MESSAGE_BYTES} bytes"
            if _kind(data) in CLIENT_MESSAGES:
                await backend.send(data)

    async def downstream() -> tuple[int, str]:
        async for m in backend:
            if isinstance(m, bytes):
                await ws.send_bytes(m)
            else:
                await ws.send_text(m)
        return 1000, ""

    async def token() -> tuple[int, str]:
        while await watch.current() is not None:
            await asyncio.sleep(TOKEN_RECHECK_S)
        return 4401, "token revoked or expired"

    tasks = [asyncio.create_task(f()) for f in (upstream, downstream, token)]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finished = next(iter(done))
        try:
            code, reason = finished.result()
        except (WebSocketDisconnect, websockets.ConnectionClosed):
            code, reason = 1000, ""
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    with contextlib.suppress(RuntimeError, WebSocketDisconnect):
        await ws.close(code=code, reason=reason)
