"""/users: accounts of people and scripts, each with one role (viewer < operator < admin).

Admins only. A user is never deleted (the audit log and the runs name it); take its tokens away
instead (/tokens). The last admin cannot be demoted: nobody could manage the service after."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlmodel import Session, col, func, select

from db.models import ApiToken, User, UserCreate, UserPublic, UserUpdate
from server.deps import Admin, DbSession, PathId, Principals, add_unique
from server.errors import errors

router = APIRouter(prefix="/users", tags=["users and tokens"])


def _public(db: Session, user: User) -> UserPublic:
    n = db.exec(
        select(func.count()).select_from(ApiToken).where(ApiToken.user_id == user.id, ApiToken.revoked == False)  # noqa: E712
    ).one()
    return UserPublic.model_validate(user, update={"active_tokens": int(n)})


def get_user_row(db: Session, user_id: int) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise HTTPException(404, f"no user {user_id}")
    return user


@router.post("", response_model=UserPublic, status_code=201, responses=errors(409))
def create_user(body: UserCreate, db: DbSession, _: Admin) -> UserPublic:
    user = User(name=body.name, role=body.role)
    add_unique(db, user, f"a user named {body.name!r} exists")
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
