"""The service's front door: an ASGI middleware that every HTTP request and WebSocket passes
before any route, body parsing or database work (issue #21).

- **Host allow-list** (``Settings.allowed_hosts``; the loopback names by default): any other
  ``Host`` is a 400, which stops DNS rebinding. A WebSocket's ``Origin``, when sent, must name an
  allowed host (else the handshake is refused, 403).
- **Body size**: a declared ``Content-Length`` above :data:`MAX_BODY_BYTES` is a 413 before a
  byte is read; a body without one is read up to that bound and refused past it.
- **Authentication before the body**: a write (POST, PUT, PATCH, DELETE) needs a bearer token
  that is valid (from the cache of tokens authorized lately, else the database) before its body
  is read: a wrong token with a broken body is a 401, not a 422. (The route's dependency checks
  the token again, with the role: this is a pre-check, the cache of tokens authorized lately
  first.)
- **Failed-auth throttling**: a client (by address) with :data:`THROTTLE_FAILURES` refused
  tokens within :data:`THROTTLE_WINDOW_S` gets 429 (``Retry-After``) for every request that does
  not carry a valid token. A valid token is never throttled, so an operator's E-STOP always
  gets through.
- **Security headers** on every response (``X-Content-Type-Options``, ``X-Frame-Options``,
  ``Referrer-Policy``, ``Cross-Origin-Opener-Policy``) and a strict ``Content-Security-Policy``
  on HTML pages: scripts, styles and fetches from the service itself, the E-STOP relay's
  WebSocket and the 3D view's frame named explicitly, nothing from elsewhere.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from typing import Any

from server.auth import PrincipalCache, hash_token, lookup_sha256

__all__ = ["MAX_BODY_BYTES", "THROTTLE_FAILURES", "THROTTLE_WINDOW_S", "FailedAuth", "Guard", "default_allowed_hosts"]

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_BODY_BYTES = 1 << 20  # 1 MiB: a scenario or a parameter set is a few kB
THROTTLE_FAILURES = 20
THROTTLE_WINDOW_S = 60.0
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
SECURITY_HEADERS = (
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
)


def default_allowed_hosts(bind_host: str) -> tuple[str, ...]:
    """The loopback names, and the host the service is bound to when it is a name or address
    of its own (for every address, 0.0.0.0 / ::, set the names explicitly)."""
    extra = () if bind_host in (*LOOPBACK_NAMES, "0.0.0.0", "::", "") else (bind_host,)
    return (*LOOPBACK_NAMES, *extra)


class FailedAuth:
    """Refusals per key within a sliding window (thread-safe, bounded): refused tokens per client
    address here, refused sign-ins per account name in server.routers.auth."""

    def __init__(self, limit: int = THROTTLE_FAILURES, window_s: float = THROTTLE_WINDOW_S) -> None:
        self.limit, self.window_s = limit, window_s
        self._by_client: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _recent(self, client: str, now: float) -> deque[float]:
        q = self._by_client.get(client, deque())  # an address with no refusals gets no entry
        while q and now - q[0] > self.window_s:
            q.popleft()
        return q

    def add(self, client: str) -> None:
        now = time.monotonic()
        with self._lock:
            self._by_client[client] = q = self._recent(client, now)
            q.append(now)
            if len(self._by_client) > 10_000:  # bounded: forget the quiet ones
                for c in [c for c, q in self._by_client.items() if not q]:
                    del self._by_client[c]

    def clear(self, client: str) -> None:
        with self._lock:
            self._by_client.pop(client, None)

    def blocked(self, client: str) -> float | None:
        """Seconds until ``client`` may try again, or None when it may now."""
        now = time.monotonic()
        with self._lock:
            q = self._recent(client, now)
            return max(1.0, self.window_s - (now - q[0])) if len(q) >= self.limit else None


def _hostname(host: str) -> str:
    """``Host`` header → host name, without the port (IPv6 without its brackets), lower case."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


class Guard:
    def __init__(
        self,
        app: ASGIApp,
        *,
        allowed_hosts: Iterable[str],
        db: Callable[[], Any],
        principals: Callable[[], PrincipalCache],
        failed: FailedAuth,
        csp_sources: Callable[[str], dict[str, str]],
        max_body: int = MAX_BODY_BYTES,
    ) -> None:
        """``db`` / ``principals``: the app's database engine and token cache (set in its
        lifespan, hence callables); ``csp_sources(hostname)`` → extra CSP sources for the page
        the client reached at ``hostname`` ({"connect-src": "ws://...", "frame-src": "..."})."""
        self.app = app
        self.allowed = frozenset(h.lower().strip("[]") for h in allowed_hosts)
        self.db, self.principals, self.failed = db, principals, failed
        self.csp_sources = csp_sources
        self.max_body = max_body

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        hostname = _hostname(headers.get("host", ""))
        if scope["type"] == "websocket":
            origin = headers.get("origin")
            if hostname not in self.allowed or (origin is not None and _hostname(origin.split("://", 1)[-1]) not in self.allowed):
                await send({"type": "websocket.close", "code": 4403, "reason": "host or origin not allowed"})
                return
            await self.app(scope, receive, send)
            return
        if hostname not in self.allowed:
            await _respond(
                send, 400, {"detail": f"host {hostname!r} is not served here (allowed: {', '.join(sorted(self.allowed))})"}
            )
            return
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await _respond(send, 413, {"detail": f"request body larger than {self.max_body} bytes"})
            return
        client = (scope.get("client") or ("?", 0))[0]
        auth = headers.get("authorization", "")
        token = auth[7:].strip() if auth[:7].lower() == "bearer " else ""
        principal = await self._principal(token) if token else None
        if principal is None:
            wait = self.failed.blocked(client)
            if wait is not None:
                await _respond(send, 429, {"detail": "too many refused tokens from this address: wait"}, retry_after=wait)
                return
            if scope["method"] in WRITE_METHODS and _is_api(scope["path"]):
                if token:
                    self.failed.add(client)
                detail = "unknown, revoked or expired token" if token else "missing bearer token (Authorization: Bearer <token>)"
                await _respond(send, 401, {"detail": detail}, bearer=True)
                return
        if length is None and scope["method"] in WRITE_METHODS:
            body = await _read_bounded(receive, self.max_body)
            if body is None:
                await _respond(send, 413, {"detail": f"request body larger than {self.max_body} bytes"})
                return
            receive = _replay(body)
        await self.app(scope, receive, self._with_headers(send, hostname, client if token else None))

    async def _principal(self, token: str) -> Any:
        digest = hash_token(token)
        cache = self.principals()
        who = cache.get(digest)
        if who is None:
            who = await asyncio.to_thread(lookup_sha256, self.db(), digest)
            if who is not None:
                cache.put(digest, who)
        return who

    def _with_headers(self, send: Send, hostname: str, client: str | None) -> Send:
        """``client``: whose refused token a 401 counts against (None: no token was presented)."""

        async def wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                hdrs = list(message.get("headers", []))
                names = {k.lower() for k, _ in hdrs}
                hdrs += [(k, v) for k, v in SECURITY_HEADERS if k not in names]
                ctype = next((v for k, v in hdrs if k.lower() == b"content-type"), b"")
                if ctype.startswith(b"text/html") and b"content-security-policy" not in names:  # a route may set its own
                    hdrs.append((b"content-security-policy", self._csp(hostname).encode("latin-1")))
                if message.get("status") == 401 and client is not None:
                    self.failed.add(client)  # a token the route refused (reads are checked there)
                message["headers"] = hdrs
            await send(message)

        return wrapped

    def _csp(self, hostname: str) -> str:
        extra = self.csp_sources(hostname)
        parts = {
            "default-src": "'self'",
            "script-src": "'self'",
            "style-src": "'self'",
            "img-src": "'self' data: blob:",
            "connect-src": "'self'",
            "frame-src": "'none'",
            "object-src": "'none'",
            "base-uri": "'none'",
            "form-action": "'self'",
            "frame-ancestors": "'none'",
        }
        for k, v in extra.items():
            parts[k] = v if parts.get(k) == "'none'" else f"{parts.get(k, '')} {v}".strip()
        return "; ".join(f"{k} {v}" for k, v in parts.items())


PUBLIC_PATHS = frozenset({"/health", "/docs", "/openapi.json", "/auth/status", "/auth/sign-in"})


def _is_api(path: str) -> bool:
    """A path that needs a token (sign-in itself does not: it is how one gets one)."""
    return not (path == "/" or path.startswith("/ui") or path in PUBLIC_PATHS)


async def _respond(
    send: Send, status: int, body: dict[str, Any], *, bearer: bool = False, retry_after: float | None = None
) -> None:
    data = json.dumps(body).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()), *SECURITY_HEADERS]
    if bearer:
        headers.append((b"www-authenticate", b"Bearer"))
    if retry_after is not None:
        headers.append((b"retry-after", str(int(retry_after + 0.999)).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": data})


async def _read_bounded(receive: Receive, limit: int) -> bytes | None:
    """The whole body, or None once it passes ``limit`` bytes."""
    chunks: list[bytes] = []
    size = 0
    while True:
        msg = await receive()
        if msg["type"] != "http.request":
            return b"".join(chunks)
        chunk = msg.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
        if not msg.get("more_body", False):
            return b"".join(chunks)


def _replay(body: bytes) -> Receive:
    sent = False

    async def receive() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        await asyncio.Event().wait()  # as a real client: nothing more until it disconnects
        return {"type": "http.disconnect"}

    return receive
