"""/users: accounts of people and scripts, each with one role (viewer < operator < admin).

Admins only. A user is never deleted (the audit log and the runs name it); take its tokens away
instead (/tokens). The last admin cannot be demoted: nobody could manage the service after."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from sqlmodel import Session, col, func, select

from db.models import ApiToken, PasswordSet, User, UserCreate, UserPublic, UserUpdate, utcnow
from server.accounts import check_password, end_sessions, set_password
from server.deps import Admin, DbSession, Passwords, PathId, Principals, add_unique
from server.errors import errors

router = APIRouter(prefix="/users", tags=["users and tokens"])


def _public(db: Session, user: User) -> UserPublic:
    n = db.exec(
        select(func.count()).select_from(ApiToken).where(ApiToken.user_id == user.id, ApiToken.revoked == False)  # noqa: E712
    ).one()
    return UserPublic.model_validate(user, update={"active_tokens": int(n), "has_password": user.password_hash is not None})


def get_user_row(db: Session, user_id: int) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise HTTPException(404, f"no user {user_id}")
    return user


@router.post("", response_model=UserPublic, status_code=201, responses=errors(409))
def create_user(body: UserCreate, request: Request, db: DbSession, _: Admin, pw: Passwords, principals: Principals) -> UserPublic:
    """A user; with ``password`` they can sign in (POST /auth/sign-in), else they use tokens."""
    if body.password is not None:
        check_password(body.password, body.name)  # before the user exists: a refusal leaves nothing
    user = User(name=body.name, role=body.role)
    add_unique(db, user, f"a user named {body.name!r} exists")
    if body.password is not None:
        request.state.audit_detail = f"password of {body.name!r} set at creation"
        set_password(db, user, body.password, passwords=pw, principals=principals)
    return _public(db, user)


@router.put("/{user_id}/password", response_model=UserPublic, responses=errors(404))
def reset_password(
    user_id: PathId, body: PasswordSet, request: Request, db: DbSession, who: Admin, pw: Passwords, principals: Principals
) -> UserPublic:
    """Set or reset a user's password (admins; audited). Their sign-ins end at once."""
    user = get_user_row(db, user_id)
    request.state.audit_detail = f"password of {user.name!r} reset by {who.name!r}"
    set_password(db, user, body.password, passwords=pw, principals=principals)
    return _public(db, user)


@router.delete("/{user_id}/password", response_model=UserPublic, responses=errors(404, 409))
def remove_password(user_id: PathId, request: Request, db: DbSession, who: Admin, principals: Principals) -> UserPublic:
    """Take a user's password sign-in away (they keep their script tokens; revoke those at
    /tokens). Their sign-ins end at once. Audited."""
    user = get_user_row(db, user_id)
    request.state.audit_detail = f"password of {user.name!r} removed by {who.name!r}"
    if user.role == "admin" and user.password_hash is not None:
        others = db.exec(
            select(func.count())
            .select_from(User)
            .where(User.role == "admin", col(User.password_hash).is_not(None), User.id != user.id)
        ).one()
        if int(others) == 0:
            raise HTTPException(409, f"{user.name!r} is the last admin with a password; give another admin one first")
    user.password_hash, user.password_changed_at = None, utcnow()
    db.add(user)
    db.commit()
    end_sessions(db, user)
    principals.clear()
    db.refresh(user)
    return _public(db, user)


@router.get("", response_model=list[UserPublic])
def list_users(db: DbSession, _: Admin) -> list[UserPublic]:
    return [_public(db, u) for u in db.exec(select(User).order_by(col(User.id))).all()]


@router.get("/{user_id}", response_model=UserPublic, responses=errors(404))
def get_user(user_id: PathId, db: DbSession, _: Admin) -> UserPublic:
    return _public(db, get_user_row(db, user_id))


@router.patch("/{user_id}", response_model=UserPublic, responses=errors(404, 409))
def update_user(user_id: PathId, body: UserUpdate, db: DbSession, _: Admin, principals: Principals) -> UserPublic:
    user = get_user_row(db, user_id)
    if body.role is not None and body.role != user.role:
        if user.role == "admin":
            admins = db.exec(select(func.count()).select_from(User).where(User.role == "admin")).one()
            if int(admins) <= 1:
                raise HTTPException(409, f"{user.name!r} is the last admin; make another user admin first")
        user.role = body.role
        db.add(user)
        db.commit()
        principals.clear()  # the new role holds at once, for the e-stop too
        db.refresh(user)
    return _public(db, user)
