"""Accounts' passwords and sign-ins, shared by /auth, /me and /users (issue #21).

A password is checked against the policy (server.passwords) and stored as its Argon2id hash; a
change or a reset ends the user's sign-ins (their *session* tokens) at once, and the token cache
is cleared so that their sockets close too. Scripts' tokens are not touched: an admin revokes
those at /tokens.
"""

from __future__ import annotations

from datetime import timedelta

from sqlmodel import Session, col, func, select

from db.models import ApiToken, SignedIn, User, utcnow
from server.auth import Principal, PrincipalCache, hash_token, new_token
from server.errors import invalid
from server.passwords import PasswordError, Passwords, check_policy

__all__ = ["check_password", "end_sessions", "last_way_in", "open_session", "set_password", "setup_required"]


def check_password(password: str, user_name: str, field: str = "password") -> None:
    """The policy's verdict as a 422 naming ``field``, with its reason."""
    try:
        check_policy(password, user_name)
    except PasswordError as err:
        raise invalid(field, str(err)) from err


def end_sessions(db: Session, user: User, *, keep_token_id: int | None = None) -> int:
    """Revoke ``user``'s live session tokens but ``keep_token_id``; how many. (Commits.)"""
    ended = 0
    live = select(ApiToken).where(ApiToken.user_id == user.id, ApiToken.kind == "session", ApiToken.revoked == False)  # noqa: E712
    for row in db.exec(live).all():
        if row.id != keep_token_id:
            row.revoked, row.revoked_at = True, utcnow()
            db.add(row)
            ended += 1
    db.commit()
    return ended


def set_password(
    db: Session,
    user: User,
    password: str,
    *,
    passwords: Passwords,
    principals: PrincipalCache,
    keep_token_id: int | None = None,
    field: str = "password",
) -> int:
    """Check ``password`` (a 422 on ``field`` with the reason), store its hash, end the user's
    other sign-ins. Returns how many sign-ins ended."""
    check_password(password, user.name, field)
    user.password_hash = passwords.hash(password)
    user.password_changed_at = utcnow()
    db.add(user)
    db.commit()
    db.refresh(user)
    ended = end_sessions(db, user, keep_token_id=keep_token_id)
    principals.clear()  # ended sessions lose the e-stop's cache and their sockets
    return ended


def open_session(db: Session, user: User, hours: float) -> tuple[SignedIn, Principal]:
    """A new session token for ``user``, valid ``hours``: what the response carries, and who."""
    assert user.id is not None
    tok = new_token()
    expires = utcnow() + timedelta(hours=hours)
    row = ApiToken(user_id=user.id, token_sha256=hash_token(tok), label="sign-in", kind="session", expires_at=expires)
    db.add(row)
    db.commit()
    db.refresh(row)
    assert row.id is not None
    return SignedIn(token=tok, expires_at=expires, name=user.name, role=user.role), Principal(
        user.name, user.role, user.id, row.id, expires
    )


def setup_required(db: Session) -> bool:
    """No admin can sign in with a password yet (the first admin is still to be set up)."""
    return db.exec(select(User).where(User.role == "admin", col(User.password_hash).is_not(None))).first() is None


def last_way_in(db: Session, row: ApiToken) -> bool:
    """True when revoking ``row`` would leave nobody able to act as admin: it is the last live
    admin token and no admin can sign in with a password."""
    user = db.get(User, row.user_id)
    if user is None or user.role != "admin" or row.revoked or not setup_required(db):
        return False
    active_admin_tokens = db.exec(
        select(func.count())
        .select_from(ApiToken)
        .join(User, col(User.id) == col(ApiToken.user_id))
        .where(User.role == "admin", ApiToken.revoked == False)  # noqa: E712
    ).one()
    return int(active_admin_tokens) <= 1
