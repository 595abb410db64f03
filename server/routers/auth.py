"""/auth: sign-in with a user name and a password (clinicians), the first admin's set-up, sign-out.

- ``GET /auth/status`` (no token): whether the first admin still has to be set up, how long a
  sign-in lasts, the password policy's bounds (the sign-in page shows them).
- ``POST /auth/sign-in`` {name, password} (no token) → a *session* token valid
  ``Settings.session_hours`` (12 h by default; scripts' tokens from ``POST /tokens`` last
  ``token_days``). A refusal is one 401 for an unknown name and a wrong password alike. Refusals
  count against the client's address with refused tokens (server.guard: 429 past the limit), and
  against the account: :data:`ACCOUNT_FAILURES` within :data:`ACCOUNT_WINDOW_S` hold that
  account's sign-in for the rest of the window (429), whatever address they come from.
- ``POST /auth/setup`` {name, password} with the set-up code as the bearer token: the admin
  token printed at the first start (or ``TAWE_ADMIN_TOKEN``). Allowed while no admin has a
  password; names the first admin (the code's own user, or a new admin) and signs them in. The
  printed code is revoked then: it has been on a terminal.
- ``POST /auth/sign-out``: revokes the token that calls it.

Every call is in the audit log (the middleware), with the name tried; never a password.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response
from pydantic import BaseModel
from sqlmodel import select

from db.models import ApiToken, FirstAdmin, SignedIn, SignIn, User, utcnow
from server.accounts import last_way_in, open_session, set_password, setup_required
from server.deps import Admin, DbSession, Passwords, Principals, Viewer
from server.errors import AUTH_ERRORS, errors
from server.guard import FailedAuth
from server.passwords import MAX_LENGTH, MIN_LENGTH

__all__ = ["ACCOUNT_FAILURES", "ACCOUNT_WINDOW_S", "router"]

router = APIRouter(prefix="/auth", tags=["auth"])

ACCOUNT_FAILURES = 10
ACCOUNT_WINDOW_S = 300.0
BOOTSTRAP_LABEL = "bootstrap"


class AuthStatus(BaseModel):
    setup_required: bool  # no admin has a password yet: POST /auth/setup with the printed code
    session_hours: float
    password_min_length: int = MIN_LENGTH
    password_max_length: int = MAX_LENGTH


def _signed_in(request: Request, response: Response, db: DbSession, user: User) -> SignedIn:
    out, who = open_session(db, user, request.app.state.settings.session_hours)
    request.state.principal = who  # the audit log names them
    response.headers["Cache-Control"] = "no-store"
    return out


@router.get("/status", response_model=AuthStatus)
def status(request: Request, db: DbSession) -> AuthStatus:
    return AuthStatus(setup_required=setup_required(db), session_hours=request.app.state.settings.session_hours)


@router.post("/sign-in", response_model=SignedIn, responses=errors(401, 413, 429))
def sign_in(body: SignIn, request: Request, response: Response, db: DbSession, pw: Passwords) -> SignedIn:
    """Sign in with a user name and password: a session token (Authorization: Bearer ...)."""
    accounts: FailedAuth = request.app.state.account_failures  # keyed by the name tried
    wait = accounts.blocked(body.name)
    request.state.audit_detail = f"sign-in as {body.name!r}"
    if wait is not None:
        raise HTTPException(
            429,
            "too many refused sign-ins for this account: wait, or ask an admin",
            headers={"Retry-After": str(int(wait + 0.999))},
        )
    user = db.exec(select(User).where(User.name == body.name)).first()
    stored = user.password_hash if user is not None else None
    if not pw.verify(stored, body.password) or user is None or stored is None:
        accounts.add(body.name)
        request.app.state.failed_auth.add((request.client or ("?", 0))[0])
        raise HTTPException(401, "wrong user name or password", headers={"WWW-Authenticate": "Bearer"})
    accounts.clear(body.name)
    if pw.needs_rehash(stored):  # made with older parameters: keep it current
        user.password_hash = pw.hash(body.password)
        db.add(user)
        db.commit()
    return _signed_in(request, response, db, user)


@router.post("/setup", response_model=SignedIn, responses={**AUTH_ERRORS, **errors(409)})
def setup(
    body: FirstAdmin, request: Request, response: Response, db: DbSession, who: Admin, pw: Passwords, principals: Principals
) -> SignedIn:
    """The first admin (``name``, ``password``), with the set-up code printed at the first start as
    the bearer token; signs them in and revokes the printed code."""
    if not setup_required(db):
        raise HTTPException(409, "the first admin is set up already: sign in, or ask an admin to reset a password")
    request.state.audit_detail = f"first admin {body.name!r}"
    user = db.get(User, who.user_id)
    assert user is not None
    if body.name != user.name:
        if db.exec(select(User).where(User.name == body.name)).first() is not None:
            raise HTTPException(409, f"a user named {body.name!r} exists; choose another name for the first admin")
        user = User(name=body.name, role="admin")
    set_password(db, user, body.password, passwords=pw, principals=principals)
    code = db.get(ApiToken, who.token_id)
    if code is not None and code.label == BOOTSTRAP_LABEL:
        code.revoked, code.revoked_at = True, utcnow()
        db.add(code)
        db.commit()
        principals.clear()
    return _signed_in(request, response, db, user)


@router.post("/sign-out", status_code=204, responses={**AUTH_ERRORS, **errors(409)})
def sign_out(db: DbSession, who: Viewer, principals: Principals) -> Response:
    """End this sign-in: the calling token is revoked (a script's token too, if it calls this)."""
    row = db.get(ApiToken, who.token_id)
    if row is not None and last_way_in(db, row):
        raise HTTPException(409, "this is the last way in for an admin (no admin has a password): set one up first")
    if row is not None and not row.revoked:
        row.revoked, row.revoked_at = True, utcnow()
        db.add(row)
        db.commit()
        principals.clear()
    return Response(status_code=204)
