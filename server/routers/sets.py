"""/parameter-sets and /safety-limits: versioned, validated documents."""

from __future__ import annotations

import re
from dataclasses import fields
from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, Field
from sqlmodel import col, func, select

from db.models import (
    PARAMETER_KEY,
    PARAMETER_SECTIONS,
    ParameterSet,
    ParameterSetCreate,
    ParameterSetPublic,
    SafetyLimitsCreate,
    SafetyLimitsPublic,
    SafetyLimitsSet,
    Subject,
    json_safe,
)
from server.deps import DbSession, Operator, PathId, QueryId, Viewer
from server.errors import errors, invalid, invalid_many
from tawe_engine.errors import ConfigError
from tawe_engine.pipeline import PipelineConfig, config_with_changes
from tawe_engine.pipeline import parameter_catalogue as engine_parameter_catalogue
from tawe_engine.safety import SafetyLimits

router = APIRouter(tags=["parameter sets and safety limits"])
SECTIONS = PARAMETER_SECTIONS


def safety_limits_from(doc: dict[str, Any]) -> SafetyLimits:
    known = {f.name for f in fields(SafetyLimits)}
    bad = sorted(set(doc) - known)
    if bad:
        raise invalid(f"limits.{bad[0]}", f"unknown field(s) {', '.join(bad)} (known: {', '.join(sorted(known))})")
    kw: dict[str, Any] = {k: (tuple(tuple(x) for x in v) if k.startswith("rom_") else v) for k, v in doc.items()}
    try:
        return SafetyLimits(**kw)
    except ConfigError as err:
        field = err.field.removeprefix("safety.") if err.field else None
        raise invalid_many([(("body", "limits", *([field] if field else [])), err.message)]) from None
    except (TypeError, ValueError) as err:
        raise invalid("limits", str(err)) from None


@router.post("/parameter-sets", response_model=ParameterSetPublic, status_code=201)
def create_parameter_set(body: ParameterSetCreate, db: DbSession, _: Operator) -> ParameterSet:
    bad = [k for k in body.values if not re.fullmatch(PARAMETER_KEY, k)]
    if bad:
        raise invalid_many(
            [(("body", "values", k), f"{k!r} is not section.field with a section in {', '.join(SECTIONS)}") for k in bad]
        )
    # the engine's own validation, on its default configuration (a run applies the set to its
    # scenario's configuration, validated again then)
    try:
        config_with_changes(PipelineConfig(), dict(body.values), armed=False)
    except ConfigError as err:
        key = err.field if err.field in body.values else None
        raise invalid_many([(("body", "values", *([key] if key else [])), err.message if key else str(err))]) from None
    latest = db.exec(select(func.max(ParameterSet.version)).where(ParameterSet.name == body.name)).one()
    ps = ParameterSet(name=body.name, version=int(latest or 0) + 1, values=body.values)
    db.add(ps)
    db.commit()
    db.refresh(ps)
    return ps


class ParameterInfo(BaseModel):
    key: str
    value: Any = Field(description="the engine's default")
    live: bool = Field(description="may change while torque is enabled (safety limits: only tighter)")


@router.get("/parameter-sets/catalogue", response_model=list[ParameterInfo])
def parameter_catalogue(_: Viewer) -> list[dict[str, Any]]:
    """Every key a parameter set may hold, with the engine's default value (the dashboard's
    parameter-set form is built from it)."""
    return engine_parameter_catalogue(PipelineConfig())


@router.get("/parameter-sets", response_model=list[ParameterSetPublic])
def list_parameter_sets(db: DbSession, _: Viewer) -> list[ParameterSet]:
    return list(db.exec(select(ParameterSet).order_by(col(ParameterSet.id))).all())


@router.get("/parameter-sets/{ps_id}", response_model=ParameterSetPublic, responses=errors(404))
def get_parameter_set(ps_id: PathId, db: DbSession, _: Viewer) -> ParameterSet:
    ps = db.get(ParameterSet, ps_id)
    if ps is None:
        raise HTTPException(404, f"no parameter set {ps_id}")
    return ps


@router.post("/safety-limits", response_model=SafetyLimitsPublic, status_code=201)
def create_safety_limits(body: SafetyLimitsCreate, db: DbSession, _: Operator) -> SafetyLimitsSet:
    if db.get(Subject, body.subject_id) is None:
        raise invalid("subject_id", f"no subject {body.subject_id}")
    lim = safety_limits_from(body.limits)
    latest = db.exec(select(func.max(SafetyLimitsSet.version)).where(SafetyLimitsSet.subject_id == body.subject_id)).one()
    row = SafetyLimitsSet(subject_id=body.subject_id, version=int(latest or 0) + 1, limits=json_safe(lim.as_dict()))
    db.add(row)
    db.commit()
    db.refresh(row)
    return row


@router.get("/safety-limits", response_model=list[SafetyLimitsPublic])
def list_safety_limits(db: DbSession, _: Viewer, subject_id: QueryId = None) -> list[SafetyLimitsSet]:
    q = select(SafetyLimitsSet).order_by(col(SafetyLimitsSet.id))
    if subject_id is not None:
        q = q.where(SafetyLimitsSet.subject_id == subject_id)
    return list(db.exec(q).all())
