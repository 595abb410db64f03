"""Bearer tokens with roles viewer < operator < admin (only SHA-256 hashes are stored).

The bootstrap admin token comes from ``TAWE_ADMIN_TOKEN`` or is generated at the first start
and printed once; it is never stored in clear text."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from sqlalchemy.engine import Engine
from sqlmodel import Session, select

from db.models import ROLES, ApiToken, User

__all__ = ["Principal", "bootstrap_admin", "hash_token", "issue_token", "lookup", "role_at_least"]


@dataclass(frozen=True)
class Principal:
    name: str
    role: str


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def role_at_least(role: str, needed: str) -> bool:
    return ROLES.index(role) >= ROLES.index(needed)


def issue_token(db: Engine, name: str, role: str, token: str | None = None) -> str:
    """Create (or reuse) the user ``name`` with ``role`` and give it a new token."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}")
    tok = token or secrets.token_urlsafe(32)
    with Session(db) as s:
        user = s.exec(select(User).where(User.name == name)).first()
        if user is None:
            user = User(name=name, role=role)
            s.add(user)
            s.commit()
            s.refresh(user)
        assert user.id is not None
        s.add(ApiToken(user_id=user.id, token_sha256=hash_token(tok)))
        s.commit()
    return tok


def lookup(db: Engine, token: str) -> Principal | None:
    with Session(db) as s:
        row = s.exec(select(ApiToken).where(ApiToken.token_sha256 == hash_token(token), ApiToken.revoked == False)).first()  # noqa: E712
        if row is None:
            return None
        user = s.get(User, row.user_id)
        return Principal(user.name, user.role) if user is not None else None


def bootstrap_admin(db: Engine, env_token: str | None) -> str | None:
    """Make sure an admin can sign in. Returns a newly generated token (print it once) or None."""
    with Session(db) as s:
        has_admin = s.exec(select(User).where(User.role == "admin")).first() is not None
    if env_token:
        if lookup(db, env_token) is None:
            issue_token(db, "admin", "admin", env_token)
        return None
    if has_admin:
        return None
    return issue_token(db, "admin", "admin")
