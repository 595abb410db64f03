"""/tokens: bearer tokens. Admins issue and revoke tokens for any user; every user can list and
revoke their own (a lost laptop) and issue themselves a new one (rotation).

The token itself is in the response that issues it and nowhere else: only its SHA-256 is stored.
Revoking is idempotent. The last active admin token cannot be revoked through the API while no
admin has a password to sign in with (``TAWE_ADMIN_TOKEN`` at the next start restores an admin
token in any case)."""

from __future__ import annotations

from datetime import timedelta

from fastapi import APIRouter, HTTPException, Request
from sqlmodel import col, select

from db.models import ApiToken, TokenCreate, TokenIssued, TokenPublic, utcnow
from server.accounts import last_way_in
from server.auth import Principal, hash_token, new_token, role_at_least
from server.deps import DbSession, PathId, Principals, QueryId, Viewer
from server.errors import errors, invalid
from server.routers.users import get_user_row

router = APIRouter(prefix="/tokens", tags=["users and tokens"])


def _may_manage(who: Principal, user_id: int) -> None:
    if who.user_id != user_id and not role_at_least(who.role, "admin"):
        raise HTTPException(403, f"only admins manage other users' tokens; your token has {who.role}")


@router.post("", response_model=TokenIssued, status_code=201, responses=errors(404))
def issue(body: TokenCreate, request: Request, db: DbSession, who: Viewer) -> TokenIssued:
    """A new token for ``user_id`` (yourself, or anyone for an admin), valid ``expires_in_days``
    (default ``Settings.token_days``, 90) and never past the issuing token's own expiry: a stolen
    token cannot outlive itself by minting another."""
    _may_manage(who, body.user_id)
    get_user_row(db, body.user_id)
    days = body.expires_in_days if body.expires_in_days is not None else request.app.state.settings.token_days
    expires = utcnow() + timedelta(days=days)
    if who.expires_at is not None and expires > who.expires_at:
        if body.expires_in_days is not None:
            raise invalid("expires_in_days", f"must end by the issuing token's own expiry ({who.expires_at.isoformat()})")
        expires = who.expires_at
    tok = new_token()
    row = ApiToken(user_id=body.user_id, token_sha256=hash_token(tok), label=body.label, expires_at=expires)
    db.add(row)
    db.commit()
    db.refresh(row)
    return TokenIssued.model_validate(row, update={"token": tok})


@router.get("", response_model=list[TokenPublic])
def list_tokens(db: DbSession, who: Viewer, user_id: QueryId = None) -> list[ApiToken]:
    """Admins see every token (or one user's); others see their own."""
    if not role_at_least(who.role, "admin"):
        if user_id is not None and user_id != who.user_id:
            raise HTTPException(403, f"only admins list other users' tokens; your token has {who.role}")
        user_id = who.user_id
    q = select(ApiToken).order_by(col(ApiToken.id))
    if user_id is not None:
        q = q.where(ApiToken.user_id == user_id)
    return list(db.exec(q).all())


@router.post("/{token_id}/revoke", response_model=TokenPublic, responses=errors(404, 409))
def revoke(token_id: PathId, db: DbSession, who: Viewer, principals: Principals) -> ApiToken:
    row = db.get(ApiToken, token_id)
    if row is None:
        raise HTTPException(404, f"no token {token_id}")
    _may_manage(who, row.user_id)
    if row.revoked:
        return row
    if last_way_in(db, row):
        raise HTTPException(409, "this is the last active admin token; issue another admin token first")
    row.revoked, row.revoked_at = True, utcnow()
    db.add(row)
    db.commit()
    principals.clear()  # the e-stop's cache of authorized tokens must not outlive it
    db.refresh(row)
    return row
