"""/parameter-sets and /safety-limits: versioned, validated documents."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from fastapi import APIRouter, HTTPException
from sqlmodel import col, func, select

from db.models import (
    ParameterSet,
    ParameterSetCreate,
    ParameterSetPublic,
    SafetyLimitsCreate,
    SafetyLimitsPublic,
    SafetyLimitsSet,
    Subject,
    json_safe,
)
from server.deps import DbSession, Operator, Viewer
from tawe_engine.errors import ConfigError
from tawe_engine.safety import SafetyLimits

router = APIRouter(tags=["parameter sets and safety limits"])
SECTIONS = ("controller", "safety", "reference", "wki", "vme", "pipeline")


def safety_limits_from(doc: dict[str, Any]) -> SafetyLimits:
    known = {f.name for f in fields(SafetyLimits)}
    bad = sorted(set(doc) - known)
    if bad:
        raise HTTPException(422, f"limits: unknown field(s) {', '.join(bad)} (known: {', '.join(sorted(known))})")
    kw: dict[str, Any] = {k: (tuple(tuple(x) for x in v) if k.startswith("rom_") else v) for k, v in doc.items()}
    try:
        return SafetyLimits(**kw)
    except (ConfigError, TypeError, ValueError) as err:
        raise HTTPException(422, f"limits: {err}") from None


@router.post("/parameter-sets", response_model=ParameterSetPublic, status_code=201)
def create_parameter_set(body: ParameterSetCreate, db: DbSession, _: Operator) -> ParameterSet:
    for key in body.values:
        sec, _dot, name = key.partition(".")
        if sec not in SECTIONS or not name:
            raise HTTPException(422, f"values: {key!r} is not section.field with a section in {', '.join(SECTIONS)}")
    latest = db.exec(select(func.max(ParameterSet.version)).where(ParameterSet.name == body.name)).one()
    ps = ParameterSet(name=body.name, version=int(latest or 0) + 1, values=body.values)
    db.add(ps)
    db.commit()
    db.refresh(ps)
    return ps


@router.get("/parameter-sets", response_model=list[ParameterSetPublic])
def list_parameter_sets(db: DbSession, _: Viewer) -> list[ParameterSet]:
    return list(db.exec(select(ParameterSet).order_by(col(ParameterSet.id))).all())


@router.get("/parameter-sets/{ps_id}", response_model=ParameterSetPublic)
def get_parameter_set(ps_id: int, db: DbSession, _: Viewer) -> ParameterSet:
    ps = db.get(ParameterSet, ps_id)
    if ps is None:
        raise HTTPException(404, f"no parameter set {ps_id}")
    return ps


@router.post("/safety-limits", response_model=SafetyLimitsPublic, status_code=201)
def create_safety_limits(body: SafetyLimitsCreate, db: DbSession, _: Operator) -> SafetyLimitsSet:
    if db.get(Subject, body.subject_id) is None:
        raise HTTPException(422, f"subject_id: no subject {body.subject_id}")
    lim = safety_limits_from(body.limits)
    latest = db.exec(select(func.max(SafetyLimitsSet.version)).where(SafetyLimitsSet.subject_id == body.subject_id)).one()
    row = SafetyLimitsSet(subject_id=body.subject_id, version=int(latest or 0) + 1, limits=json_safe(lim.as_dict()))
    db.add(row)
    db.commit()
    db.refresh(row)
    return row


@router.get("/safety-limits", response_model=list[SafetyLimitsPublic])
def list_safety_limits(db: DbSession, _: Viewer, subject_id: int | None = None) -> list[SafetyLimitsSet]:
    q = select(SafetyLimitsSet).order_by(col(SafetyLimitsSet.id))
    if subject_id is not None:
        q = q.where(SafetyLimitsSet.subject_id == subject_id)
    return list(db.exec(q).all())
