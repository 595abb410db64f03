"""What every long-lived WebSocket of the service shares: its caller is checked again while it
is open, so that a revoked or expired token (or a user whose role changed) loses the socket
within :data:`TOKEN_RECHECK_S`."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from server.auth import Principal, PrincipalCache

__all__ = ["TOKEN_RECHECK_S", "PrincipalWatch"]

TOKEN_RECHECK_S = 0.25  # an open socket notices a revoked token this fast


class PrincipalWatch:
    """``await current()`` → the socket's principal now, or None once its token is gone. It looks
    the token up again (``relookup``, on a worker thread) only when the service's token cache was
    cleared since (a revoke or a user change) or the token expired: a cheap call otherwise."""

    def __init__(self, cache: PrincipalCache, relookup: Callable[[], Principal | None], who: Principal) -> None:
        self.cache, self.relookup = cache, relookup
        self.who: Principal | None = who
        self.generation = cache.generation

    async def current(self) -> Principal | None:
        if self.who is not None and (self.cache.generation != self.generation or self.who.expired()):
            self.generation = self.cache.generation
            self.who = await asyncio.to_thread(self.relookup)
        return self.who
