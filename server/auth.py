"""Bearer tokens with roles viewer < operator < admin (only SHA-256 hashes are stored).

The bootstrap admin token comes from ``TAWE_ADMIN_TOKEN`` or is generated at the first start
and printed once; it is never stored in clear text."""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy.engine import Engine
from sqlmodel import Session, select

from db.models import ROLES, ApiToken, User, utcnow

__all__ = [
    "Principal",
    "PrincipalCache",
    "bootstrap_admin",
    "hash_token",
    "issue_token",
    "lookup",
    "lookup_sha256",
    "lookup_token_id",
    "new_token",
    "role_at_least",
]


@dataclass(frozen=True)
class Principal:
    name: str
    role: str
    user_id: int = 0
    token_id: int = 0
    expires_at: datetime | None = None  # the token's (None: never)

    def expired(self, now: datetime | None = None) -> bool:
        return self.expires_at is not None and (now or utcnow()) >= self.expires_at


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def role_at_least(role: str, needed: str) -> bool:
    return ROLES.index(role) >= ROLES.index(needed)


def new_token() -> str:
    """A fresh bearer token: 32 random bytes, URL-safe base64 (43 characters)."""
    return secrets.token_urlsafe(32)


def issue_token(db: Engine, name: str, role: str, token: str | None = None, label: str = "") -> str:
    """Create (or reuse) the user ``name`` with ``role`` and give it a new token."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}")
    tok = token or new_token()
    with Session(db) as s:
        user = s.exec(select(User).where(User.name == name)).first()
        if user is None:
            user = User(name=name, role=role)
            s.add(user)
            s.commit()
            s.refresh(user)
        assert user.id is not None
        s.add(ApiToken(user_id=user.id, token_sha256=hash_token(tok), label=label))
        s.commit()
    return tok


class PrincipalCache:
    """Tokens (by SHA-256) this service authorized lately, for the e-stop's fast path only: an
    e-stop must not wait for the database (a busy SQLite file, a PostgreSQL round trip, the
    threads of a loaded machine). The service clears it whenever a token is revoked or a user
    changed; an entry is also forgotten after ``ttl_s``, which bounds what a change made by
    another process can leave — and what it leaves is a revoked token that can still stop the
    device for a minute, never one that can move it."""

    def __init__(self, ttl_s: float = 60.0) -> None:
        self.ttl_s = ttl_s
        self._d: dict[str, tuple[Principal, float]] = {}
        self._lock = threading.Lock()
        self.generation = 0  # counts clears: a holder of an open socket re-checks its token when it moves

    def get(self, token_sha256: str) -> Principal | None:
        with self._lock:
            hit = self._d.get(token_sha256)
            if hit is None or time.monotonic() - hit[1] > self.ttl_s or hit[0].expired():
                return None
            return hit[0]

    def put(self, token_sha256: str, who: Principal) -> None:
        with self._lock:
            self._d[token_sha256] = (who, time.monotonic())

    def clear(self) -> None:
        with self._lock:
            self._d.clear()
            self.generation += 1


def lookup(db: Engine, token: str) -> Principal | None:
    return lookup_sha256(db, hash_token(token))


def lookup_sha256(db: Engine, token_sha256: str) -> Principal | None:
    with Session(db) as s:
        row = s.exec(select(ApiToken).where(ApiToken.token_sha256 == token_sha256, ApiToken.revoked == False)).first()  # noqa: E712
        return _principal(s, row)


def lookup_token_id(db: Engine, token_id: int) -> Principal | None:
    """The principal of the live token ``token_id`` (what a 3D view ticket names), or None."""
    with Session(db) as s:
        return _principal(s, s.get(ApiToken, token_id))


def _principal(s: Session, row: ApiToken | None) -> Principal | None:
    """A token row's principal, or None when it is missing, revoked, expired or has no user."""
    if row is None or row.revoked:
        return None
    user = s.get(User, row.user_id)
    if user is None or user.id is None or row.id is None:
        return None
    who = Principal(user.name, user.role, user.id, row.id, _aware(row.expires_at))
    return None if who.expired() else who


def _aware(t: datetime | None) -> datetime | None:
    """A stored instant as UTC (SQLite hands naive datetimes back)."""
    return t if t is None or t.tzinfo is not None else t.replace(tzinfo=UTC)


def bootstrap_admin(db: Engine, env_token: str | None) -> str | None:
    """Make sure an admin can sign in. Returns a newly generated token (print it once) or None."""
    with Session(db) as s:
        has_admin = s.exec(select(User).where(User.role == "admin")).first() is not None
    if env_token:
        # the operator of the service says this token is the admin's: make it so, even if it
        # was revoked through the API or its user lost the admin role
        digest = hash_token(env_token)
        with Session(db) as s:
            known = s.exec(select(ApiToken).where(ApiToken.token_sha256 == digest)).first() is not None
        if not known:
            issue_token(db, "admin", "admin", env_token, label="TAWE_ADMIN_TOKEN")
        with Session(db) as s:
            row = s.exec(select(ApiToken).where(ApiToken.token_sha256 == digest)).one()
            row.revoked, row.revoked_at = False, None
            user = s.get(User, row.user_id)
            if user is not None and user.role != "admin":
                user.role = "admin"
                s.add(user)
            s.add(row)
            s.commit()
        return None
    if has_admin:
        return None
    return issue_token(db, "admin", "admin", label="bootstrap")
