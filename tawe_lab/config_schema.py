"""Pydantic sections generated from the engine's parameter declarations (:mod:`tawe_engine.schema`).

The scenario's engine sections (``[safety]`` whole; the controller gains, ``model_divisor`` and
``wki_divisor``) are not written field by field: :func:`section_model` builds them from the
declarations of the engine config dataclasses, so a bound, a unit or a doc changes in one
place and the scenario, its JSON schema (``docs/scenario.schema.json``), the parameter sets,
the safety-limits versions and the live changes all follow. :func:`engine_values` reads a
section back as keyword arguments for the dataclass it came from: no hand-written mapping.
"""

from __future__ import annotations

from dataclasses import MISSING, fields
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from tawe_engine.errors import ConfigError
from tawe_engine.schema import Spec, spec_of

__all__ = ["StrictSection", "engine_values", "markdown_table", "section_model"]

ENGINE_FIELDS = "__engine_fields__"


class StrictSection(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _leaf(s: Spec) -> Any:
    if s.kind == "bool":
        return Annotated[bool, Field(strict=True)]
    if s.kind == "str":
        return Literal[s.choices] if s.choices else Annotated[str, Field(strict=True)]  # type: ignore[valid-type]
    bounds: dict[str, Any] = {}
    if s.lo is not None:
        bounds["gt" if s.lo_open else "ge"] = s.lo
    if s.hi is not None:
        bounds["lt" if s.hi_open else "le"] = s.hi
    if s.kind == "int":
        return Annotated[int, Field(strict=True, **bounds)]
    return Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds)]


def _annotation(s: Spec, shape: tuple[int, ...]) -> Any:
    t: Any = _leaf(s)
    for n in reversed(shape):
        t = tuple.__class_getitem__((t, ...) if n == -1 else (t,) * n)  # type: ignore[attr-defined]
    return t | None if s.nullable else t


def _description(s: Spec) -> str:
    unit = f" [{s.unit}]" if s.unit and s.unit != "1" else ""
    eq = f" ({s.eq})" if s.eq else ""
    return f"{s.doc}{unit}{eq}"


def section_model(
    name: str,
    sources: list[tuple[type, tuple[str, ...] | None]],
    *,
    doc: str,
    base: type[BaseModel] = StrictSection,
    defaults: dict[str, Any] | None = None,
    shapes: dict[str, tuple[int, ...]] | None = None,
    cross_check: bool = True,
) -> type[BaseModel]:
    """A frozen, extra-forbidding pydantic model with one field per declared engine field of
    each ``(dataclass, names)`` in ``sources`` (``names`` None: all declared fields), bounds,
    integer-ness, shape and description from the declaration. ``defaults`` and ``shapes``
    override the engine's (a scenario's gains are per DOF of the wrist, (2,)). When a source is
    taken whole (and ``cross_check``), the section is also checked by building the dataclass (its
    cross-field rules)."""
    defaults = defaults or {}
    shapes = shapes or {}
    spec_fields: dict[str, Any] = {}
    owners: dict[type, tuple[str, ...]] = {}
    whole: list[type] = []
    for cls, names in sources:
        declared = {f.name: (f, s) for f in fields(cls) if (s := spec_of(f)) is not None}
        chosen = tuple(declared) if names is None else names
        if names is None and cross_check:
            whole.append(cls)
        for n in chosen:
            f, s = declared[n]
            default = defaults.get(n, f.default if f.default is not MISSING else None)
            spec_fields[n] = (_annotation(s, shapes.get(n, s.shape)), Field(default=default, description=_description(s)))
        owners[cls] = chosen

    def _cross_checked(self: BaseModel) -> BaseModel:
        for cls in whole:
            try:
                cls(**engine_values(self, cls))
            except ConfigError as err:
                raise ValueError(err.message + (f" ({err.field})" if err.field else "")) from None
        return self

    validators: dict[str, Any] = {"_cross_checked": model_validator(mode="after")(_cross_checked)} if whole else {}
    model = create_model(name, __base__=base, __doc__=doc, __validators__=validators, **spec_fields)  # type: ignore[call-overload]
    setattr(model, ENGINE_FIELDS, owners)
    return model  # type: ignore[no-any-return]


def engine_values(section: BaseModel, cls: type) -> dict[str, Any]:
    """The keyword arguments of ``cls`` that a generated section holds."""
    owners: dict[type, tuple[str, ...]] = getattr(type(section), ENGINE_FIELDS)
    return {n: getattr(section, n) for n in owners[cls]}


def _fmt(v: Any) -> str:
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "null" if v is None else str(v)


_LIVE_TEXT = {"lower": "only lower", "higher": "only higher", "inside": "only narrower"}


def markdown_table(cls: type, section: str) -> str:
    """A Markdown table of a config's declared fields (docs/engine.md carries the one of
    SafetyLimits; a test keeps it current): key, unit, bounds, default, change while armed, doc."""
    rows = ["| key | unit | bounds | default | while armed | what it is |", "| --- | --- | --- | --- | --- | --- |"]
    for f in fields(cls):
        s = spec_of(f)
        if s is None:
            continue
        kind = {"int": "integer ", "bool": "", "str": ""}.get(s.kind, "")
        shape = {(): "", (2,): " ×2 (per DOF)", (2, 2): " [[lo, hi] WFE, [lo, hi] RUD]", (-1,): " list"}.get(
            s.shape, f" {s.shape}"
        )
        bounds = (kind + s.bounds_text() + shape).strip() or "—"
        live = _LIVE_TEXT[s.tighter] if s.tighter else ("yes" if s.live else "no")
        eq = f" ({s.eq})" if s.eq else ""
        doc = (s.doc + eq).replace("|", "\\|")
        rows.append(f"| `{section}.{f.name}` | {s.unit or '—'} | {bounds} | {_fmt(f.default)} | {live} | {doc} |")
    return "\n".join(rows)
