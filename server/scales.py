"""Clinical tremor scales entered for a session (issue #24): the upper-limb items of the TETRAS
performance subscale and of the Fahn-Tolosa-Marín tremor rating scale, item by item, before and
after the session's runs.

The scales' definitions are data (:data:`SCALES`): the items the forms show, in the scales'
own numbering, and the scores each allows. What is kept (db.models.ScaleRating) is one form
filled at one time point (``before`` or ``after``): the scores of the items rated (an item the
subject could not do is left out, not scored 0), who rated and when. A form entered again for the
same scale and time point supersedes the earlier one, which is kept: the newest is the one in
force. Totals are over the items rated; a form is ``complete`` when every item is. The change
from before to after is computed over the items rated at both, so a skipped item does not pass
for an improvement.

- **TETRAS** (Elble et al., Mov Disord 2012; the Tremor Research Group's v3.2): items 4a forward
  horizontal reach posture, 4b lateral "wing beating" posture, 4c finger-nose-finger (kinetic),
  6 Archimedes spiral and 8 dot approximation, each side, and 7 handwriting (dominant hand):
  11 ratings of 0-4 with the half points 1.5, 2.5 and 3.5 (TETRAS has no 0.5), 0-44.
- **FTM** (Fahn, Tolosa, Marín 1988): part A items 5 and 6 (right and left upper extremity:
  rest, postural, action/intention tremor), part B item 10 handwriting (dominant hand), 11-13
  drawings A, B, C and 14 pouring, each hand: 15 ratings of 0-4 in whole points, 0-60.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from sqlmodel import Session, col, select

from db.models import (
    SCALE_TIMEPOINTS,
    ScaleChange,
    ScaleDefinitionPublic,
    ScaleItemPublic,
    ScaleRating,
    ScaleRatingPublic,
    SessionScales,
)

__all__ = ["SCALES", "Scale", "ScaleItem", "changes", "problems", "public", "rating_public", "session_scales"]


@dataclass(frozen=True)
class ScaleItem:
    key: str
    number: str  # the scale's own numbering ("4a", "11")
    label: str
    side: str  # "right", "left", "dominant"


@dataclass(frozen=True)
class Scale:
    key: str
    name: str
    reference: str
    scores: tuple[float, ...]  # the scores an item may take
    items: tuple[ScaleItem, ...]

    @property
    def max_total(self) -> float:
        return max(self.scores) * len(self.items)

    def item(self, key: str) -> ScaleItem | None:
        return next((i for i in self.items if i.key == key), None)


def _both_sides(key: str, number: str, label: str) -> tuple[ScaleItem, ...]:
    return tuple(ScaleItem(f"{key}_{side}", number, label, side) for side in ("right", "left"))


TETRAS = Scale(
    key="tetras_ul",
    name="TETRAS performance subscale, upper-limb items",
    reference="Elble R. et al., Reliability of a new scale for essential tremor, Mov Disord 27(12), 2012 (TETRAS v3.2)",
    scores=(0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0),
    items=(
        *_both_sides("postural_forward", "4a", "upper limb tremor: forward horizontal reach posture"),
        *_both_sides("postural_lateral", "4b", "upper limb tremor: lateral 'wing beating' posture"),
        *_both_sides("kinetic", "4c", "upper limb tremor: kinetic, finger-nose-finger"),
        *_both_sides("spiral", "6", "Archimedes spiral"),
        ScaleItem("handwriting", "7", "handwriting", "dominant"),
        *_both_sides("dot_approximation", "8", "dot approximation"),
    ),
)

FTM = Scale(
    key="ftm_ul",
    name="Fahn-Tolosa-Marín tremor rating scale, upper-limb items",
    reference="Fahn S., Tolosa E., Marín C., Clinical rating scale for tremor, in Parkinson's Disease and Movement Disorders, 1988",
    scores=(0.0, 1.0, 2.0, 3.0, 4.0),
    items=(
        ScaleItem("rest_right", "5", "right upper extremity: rest tremor", "right"),
        ScaleItem("postural_right", "5", "right upper extremity: postural tremor", "right"),
        ScaleItem("action_right", "5", "right upper extremity: action/intention tremor", "right"),
        ScaleItem("rest_left", "6", "left upper extremity: rest tremor", "left"),
        ScaleItem("postural_left", "6", "left upper extremity: postural tremor", "left"),
        ScaleItem("action_left", "6", "left upper extremity: action/intention tremor", "left"),
        ScaleItem("handwriting", "10", "handwriting", "dominant"),
        *_both_sides("drawing_a", "11", "drawing A (spiral)"),
        *_both_sides("drawing_b", "12", "drawing B"),
        *_both_sides("drawing_c", "13", "drawing C (lines)"),
        *_both_sides("pouring", "14", "pouring"),
    ),
)

SCALES: dict[str, Scale] = {s.key: s for s in (TETRAS, FTM)}


def public() -> list[ScaleDefinitionPublic]:
    """The definitions the forms are built from (``GET /scales``)."""
    return [
        ScaleDefinitionPublic(
            scale=s.key,
            name=s.name,
            reference=s.reference,
            scores=list(s.scores),
            max_total=s.max_total,
            timepoints=list(SCALE_TIMEPOINTS),
            items=[ScaleItemPublic(key=i.key, number=i.number, label=i.label, side=i.side) for i in s.items],
        )
        for s in SCALES.values()
    ]


def problems(scale: Scale, scores: Mapping[str, float]) -> list[tuple[str, str]]:
    """What is wrong with a form's scores, as (item key, message): an item the scale does not
    have, a score it does not allow; none rated at all is a problem of the form ("")."""
    out: list[tuple[str, str]] = []
    allowed = ", ".join(f"{v:g}" for v in scale.scores)
    for key, value in scores.items():
        if scale.item(key) is None:
            out.append((key, f"{scale.key} has no item {key!r} (GET /scales lists them)"))
        elif value not in scale.scores:
            out.append((key, f"{value:g} is not a {scale.key} score: one of {allowed}"))
    if not scores:
        out.append(("", "no item rated: rate at least one (leave out only those the subject could not do)"))
    return out


def rating_public(row: ScaleRating) -> ScaleRatingPublic:
    scale = SCALES[row.scale]
    scores = {i.key: row.scores[i.key] for i in scale.items if i.key in row.scores}  # in the scale's order
    return ScaleRatingPublic(
        id=row.id or 0,
        session_id=row.session_id,
        scale=row.scale,
        timepoint=row.timepoint,
        scores=scores,
        notes=row.notes,
        rated_by=row.rated_by,
        rated_at=row.rated_at,
        total=float(sum(scores.values())),
        rated=len(scores),
        items=len(scale.items),
        max_total=scale.max_total,
        complete=len(scores) == len(scale.items),
    )


def current(rows: Iterable[ScaleRating]) -> list[ScaleRating]:
    """The form in force for each (scale, time point): the newest (``rows`` in id order)."""
    newest: dict[tuple[str, str], ScaleRating] = {}
    for r in rows:
        newest[(r.scale, r.timepoint)] = r
    return sorted(newest.values(), key=lambda r: (list(SCALES).index(r.scale), SCALE_TIMEPOINTS.index(r.timepoint)))


def changes(ratings: list[ScaleRatingPublic]) -> list[ScaleChange]:
    """Before against after, per scale with both: the totals over the items rated at both, the
    change (negative: less tremor after) and how many items it is over."""
    by = {(r.scale, r.timepoint): r for r in ratings}
    out: list[ScaleChange] = []
    for key in SCALES:
        before, after = by.get((key, "before")), by.get((key, "after"))
        if before is None or after is None:
            continue
        paired = [k for k in before.scores if k in after.scores]
        b = float(sum(before.scores[k] for k in paired))
        a = float(sum(after.scores[k] for k in paired))
        out.append(ScaleChange(scale=key, items=len(paired), before=b, after=a, change=a - b))
    return out


def session_scales(s: Session, session_id: int) -> SessionScales:
    """The forms in force for the session, their before-after changes, and how many were
    superseded (``GET /sessions/{id}/scales`` and the session report)."""
    q = select(ScaleRating).where(ScaleRating.session_id == session_id).order_by(col(ScaleRating.id))
    rows = list(s.exec(q).all())
    ratings = [rating_public(r) for r in current(rows)]
    return SessionScales(session_id=session_id, ratings=ratings, changes=changes(ratings), superseded=len(rows) - len(ratings))
