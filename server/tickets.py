"""Short-lived HMAC tickets: how a signed-in page hands a socket or a frame that cannot carry its
bearer token (a WebSocket handshake, an iframe's URL) a proof of who it is.

A ticket is ``<expiry epoch s>.<subject>.<hex HMAC-SHA256>`` under a secret made when the service
starts: it cannot be forged, it dies with the service, and it names a subject (a user name for
the E-STOP relay, a token id for the 3D view) that the verifier checks again where it matters.
"""

from __future__ import annotations

import hashlib
import hmac
import time

__all__ = ["Tickets"]


class Tickets:
    """``mint(subject)`` → ticket valid for ``ttl_s``; ``verify(ticket)`` → subject or None."""

    def __init__(self, secret: bytes, ttl_s: float) -> None:
        if len(secret) < 16 or not ttl_s > 0:
            raise ValueError("a ticket secret of at least 16 bytes and a positive lifetime")
        self.secret = secret
        self.ttl_s = ttl_s

    def _mac(self, body: str) -> str:
        return hmac.new(self.secret, body.encode(), hashlib.sha256).hexdigest()

    def mint(self, subject: str, now: float | None = None) -> str:
        body = f"{int((time.time() if now is None else now) + self.ttl_s)}.{subject}"
        return f"{body}.{self._mac(body)}"

    def verify(self, ticket: str, now: float | None = None) -> str | None:
        """The subject the ticket was minted for, or None (forged, malformed or expired)."""
        body, sep, mac = ticket.rpartition(".")
        exp, sep2, subject = body.partition(".")
        if not (sep and sep2 and exp.isdigit() and subject) or not hmac.compare_digest(mac, self._mac(body)):
            return None
        return subject if int(exp) >= (time.time() if now is None else now) else None
