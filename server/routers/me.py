"""``/me``: who the bearer token belongs to (the dashboard disables controls for viewers), and
changing one's own password."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from db.models import ApiToken, PasswordChange
from server.accounts import set_password
from server.deps import DbSession, Passwords, Principals, Viewer
from server.errors import errors, invalid
from server.routers.users import get_user_row

router = APIRouter(prefix="/me", tags=["auth"])


@router.get("")
def me(who: Viewer, db: DbSession) -> dict[str, str | int | bool | None]:
    """Who the token belongs to; ``session``: it came from a sign-in (``expires_at`` says until when)."""
    row = db.get(ApiToken, who.token_id)
    return {
        "name": who.name,
        "role": who.role,
        "user_id": who.user_id,
        "token_id": who.token_id,
        "session": row is not None and row.kind == "session",
        "expires_at": None if who.expires_at is None else who.expires_at.isoformat(),
    }


@router.put("/password", status_code=204, responses=errors(401, 409))
def change_password(
    body: PasswordChange, request: Request, db: DbSession, who: Viewer, pw: Passwords, principals: Principals
) -> Response:
    """Change your own password (the current one is needed). Your other sign-ins end; this one
    stays. A user without a password gets one from an admin (PUT /users/{id}/password)."""
    user = get_user_row(db, who.user_id)
    request.state.audit_detail = f"password of {user.name!r} changed by themselves"
    if user.password_hash is None:
        raise HTTPException(409, "you have no password yet: an admin sets the first one")
    if not pw.verify(user.password_hash, body.current_password):
        raise invalid("current_password", "the current password is wrong")
    set_password(
        db, user, body.new_password, passwords=pw, principals=principals, keep_token_id=who.token_id, field="new_password"
    )
    return Response(status_code=204)
