"""``/me``: who the bearer token belongs to (the dashboard disables controls for viewers)."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import Viewer

router = APIRouter(prefix="/me", tags=["auth"])


@router.get("")
def me(who: Viewer) -> dict[str, str | int]:
    return {"name": who.name, "role": who.role, "user_id": who.user_id, "token_id": who.token_id}
