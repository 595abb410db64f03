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

__all__ = ["Principal", "bootstrap_admin", "hash_token", "issue_token", "lookup", "new_token", "role_at_least"]


@dataclass(frozen=True)
class Principal:
    name: str
    role: str
    user_id: int = 0
    token_id: int = 0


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


def lookup(db: Engine, token: str) -> Principal | None:
    with Session(db) as s:
        row = s.exec(select(ApiToken).where(ApiToken.token_sha256 == hash_token(token), ApiToken.revoked == False)).first()  # noqa: E712
        if row is None:
            return None
        user = s.get(User, row.user_id)
        if user is None or user.id is None or row.id is None:
            return None
        return Principal(user.name, user.role, user.id, row.id)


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
