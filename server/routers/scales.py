"""/scales and /sessions/{id}/scales: the clinical scales' definitions and the forms entered for
a session, before and after (server.scales)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from db.models import (
    ScaleDefinitionPublic,
    ScaleRating,
    ScaleRatingCreate,
    ScaleRatingPublic,
    SessionScales,
)
from server.deps import DbSession, Operator, PathId, Viewer
from server.errors import errors, invalid_many
from server.routers.sessions import session_row
from server.scales import SCALES, problems, public, rating_public, session_scales

router = APIRouter(tags=["scales"])


@router.get("/scales", response_model=list[ScaleDefinitionPublic])
def definitions(_: Viewer) -> list[ScaleDefinitionPublic]:
    """The scales a session's forms are entered in: their items (the scale's numbering, the
    side), the scores an item may take, the time points."""
    return public()


@router.get("/sessions/{session_id}/scales", response_model=SessionScales, responses=errors(404))
def get_scales(session_id: PathId, db: DbSession, _: Viewer) -> SessionScales:
    session_row(db, session_id)
    return session_scales(db, session_id)


@router.post("/sessions/{session_id}/scales", response_model=ScaleRatingPublic, status_code=201, responses=errors(404))
def enter_scale(session_id: PathId, body: ScaleRatingCreate, db: DbSession, who: Operator, request: Request) -> ScaleRatingPublic:
    """A scale's form for the session at a time point: the scores of the items rated (each one
    the scale allows; an item not done is left out). Entered again, it supersedes the earlier
    form, which is kept. 422 names each wrong item."""
    session_row(db, session_id)
    bad = problems(SCALES[body.scale], body.scores)
    if bad:
        raise invalid_many([(("body", "scores", *((key,) if key else ())), msg) for key, msg in bad])
    row = ScaleRating(
        session_id=session_id,
        scale=body.scale,
        timepoint=body.timepoint,
        scores=dict(body.scores),
        notes=body.notes,
        rated_by=who.name,
    )
    db.add(row)
    db.commit()
    db.refresh(row)
    out = rating_public(row)
    request.state.audit_detail = f"{body.scale} {body.timepoint} entered for session {session_id}: total {out.total:g} over {out.rated} of {out.items} items"
    return out
