"""/parameter-sets and /safety-limits: versioned, validated documents."""

from __future__ import annotations

import re
from dataclasses import fields
from typing import TYPE_CHECKING, Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel
from sqlmodel import Field, SQLModel, col, func, select

from db.models import (
    MAX_ID,
    PARAMETER_KEY,
    PARAMETER_SECTIONS,
    ParameterSet,
    ParameterSetCreate,
    ParameterSetPublic,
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
from tawe_lab.config_schema import StrictSection, section_model

router = APIRouter(tags=["parameter sets and safety limits"])
SECTIONS = PARAMETER_SECTIONS

# The limits document of a safety-limits version: generated from tawe_engine.safety.SafetyLimits
# (bounds, units, integer counts, one (lower, upper) pair per DOF), so the API refuses what the
# engine would, field by field, before anything is stored; fields left out take the engine's
# defaults. The cross-field rules (soft inside hard inside the workspace) are the dataclass's.
if TYPE_CHECKING:
    SafetyLimitsDoc = StrictSection
else:
    SafetyLimitsDoc = section_model(
        "SafetyLimitsDoc",
        [(SafetyLimits, None)],
        doc="Safety limits (SI), every field declared once in tawe_engine.safety.SafetyLimits.",
        cross_check=False,
    )


class SafetyLimitsCreate(SQLModel):
    subject_id: int = Field(ge=1, le=MAX_ID)
    limits: SafetyLimitsDoc = Field(default_factory=SafetyLimitsDoc)


def field_loc(field: str | None) -> tuple[str | int, ...]:
    """``"safety.rom_hard_rad[0][1]"`` -> ``("rom_hard_rad", 0, 1)`` (the section dropped)."""
    if not field:
        return ()
    head, *idx = field.replace("]", "").split("[")
    return (head.split(".", 1)[-1], *(int(i) for i in idx))


def safety_limits_from(doc: dict[str, Any]) -> SafetyLimits:
    """The engine's limits from a stored or posted document; raises ConfigError naming the field."""
    known = {f.name for f in fields(SafetyLimits)}
    bad = sorted(set(doc) - known)
    if bad:
        raise ConfigError(f"unknown field(s) {', '.join(bad)} (known: {', '.join(sorted(known))})", field=f"safety.{bad[0]}")
    return SafetyLimits(**doc)


@router.post("/parameter-sets", response_model=ParameterSetPublic, status_code=201)
def create_parameter_set(body: ParameterSetCreate, db: DbSession, _: Operator) -> ParameterSet:
    bad = [k for k in body.values if not re.fullmatch(PARAMETER_KEY, k)]
    if bad:
        raise invalid_many(
            [(("body", "values", k), f"{k!r} is not section.field with a section in {', '.join(SECTIONS)}") for k in bad]
        )
    # the engine's own validation, on its default configuration with the IO-RAC feedback on (so a
    # feedback shaping is checked too; a run applies the set to its scenario's configuration,
    # validated again then)
    try:
        config_with_changes(PipelineConfig(controller_kind="iorac"), dict(body.values), armed=False)
    except ConfigError as err:
        key = (err.field or "").split("[", 1)[0]
        if key not in body.values:  # a rule between fields: name the first field it names
            key = next((k for k in body.values if (err.field or "").startswith(k.split(".", 1)[0])), "")
        raise invalid_many([(("body", "values", *([key] if key else [])), str(err))]) from None
    latest = db.exec(select(func.max(ParameterSet.version)).where(ParameterSet.name == body.name)).one()
    ps = ParameterSet(name=body.name, version=int(latest or 0) + 1, values=body.values)
    db.add(ps)
    db.commit()
    db.refresh(ps)
    return ps


class ParameterInfo(BaseModel):
    """One declared engine parameter (tawe_engine.schema): the dashboard's forms are built from these."""

    key: str
    value: Any = Field(description="the engine's default")
    unit: str
    doc: str
    kind: Literal["float", "int", "bool", "str"]
    minimum: float | None
    maximum: float | None
    exclusive_minimum: bool
    exclusive_maximum: bool
    shape: list[int] = Field(description="[] a scalar, [n] n values ([-1]: any length), [n, 2] a (lower, upper) pair per DOF")
    nullable: bool
    choices: list[str]
    live: bool = Field(description="may change while torque is enabled (safety limits: only tighter)")
    tighter: Literal["lower", "higher", "inside"] | None = Field(description="for a safety limit, which way is safer")
    eq: str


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
    try:
        lim = safety_limits_from(body.limits.model_dump())
    except ConfigError as err:
        raise invalid_many([(("body", "limits", *field_loc(err.field)), err.message)]) from None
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
