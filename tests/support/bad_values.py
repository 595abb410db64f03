"""Invalid values for every declared engine parameter, made from its declaration
(tawe_engine.schema.Spec): the same cases are thrown at every entry point (the engine configs,
the scenario, /safety-limits, /parameter-sets, a live change while armed)."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from hypothesis import strategies as st

from tawe_engine.control.controllers import ControllerConfig
from tawe_engine.control.reference import ReferenceConfig
from tawe_engine.estimation.wki import WKIConfig
from tawe_engine.pipeline import PipelineConfig
from tawe_engine.safety import SafetyLimits
from tawe_engine.schema import Spec, spec_of

# the parameter sections of a parameter set / live change and the config each key lands in
SECTIONS: dict[str, type] = {
    "safety": SafetyLimits,
    "controller": ControllerConfig,
    "reference": ReferenceConfig,
    "wki": WKIConfig,
    "pipeline": PipelineConfig,
}


def _bad_scalars(s: Spec) -> list[Any]:
    if s.kind == "bool":
        return [1, "yes", None] if not s.nullable else [1, "yes"]
    if s.kind == "str":
        return [42, True, "no-such-choice"] if s.choices else [42, True]
    out: list[Any] = [math.nan, math.inf, -math.inf, "3", True]
    if not s.nullable:
        out.append(None)
    if s.lo is not None:
        out += [s.lo - 1.0 - abs(s.lo), -1e9] + ([s.lo] if s.lo_open else [])
    if s.hi is not None:
        out += [s.hi * 10.0 + 1.0, 1e9] + ([s.hi] if s.hi_open else [])
    if s.kind == "int":
        lo = int(s.lo) if s.lo is not None else 0
        out += [lo + 0.5, float(lo + 1)]  # fractional, and a count written as a float
    return out


def _element(default: Any, depth: int) -> Any:
    v = default
    for _ in range(depth):
        v = v[0] if isinstance(v, tuple | list) and v else 0.0
    return v


def bad_values(s: Spec, default: Any) -> list[Any]:
    """Values that must be refused for a field declared ``s`` whose valid default is ``default``."""
    if not s.shape:
        return _bad_scalars(s)
    n = s.shape[0]
    good = list(default) if isinstance(default, tuple | list) and default else None
    out: list[Any] = [0.5, "x"]  # a scalar where a list is due, a string
    if good is not None:
        if n != -1:
            out += [good[:-1], [*good, good[-1]]]  # one entry short (one DOF only), one too many
        for bad in _bad_scalars(s)[:3] if not s.shape[1:] else []:
            out.append([bad, *good[1:]])  # NaN / inf in the first element
        if s.shape[1:]:
            inner = list(good[0])
            out.append([[math.nan, inner[1]], *good[1:]])
            out.append([[-20.0, 20.0], *good[1:]])  # ±20 rad
            out.append([inner, *good[1:], inner][: len(good) - 1])  # one pair only
        elif s.hi is not None:
            out.append([s.hi * 10.0 + 1.0, *good[1:]])
    elif n == -1:
        out += [[math.nan], [math.inf]]
    return out


def field_cases(cls: type, *, only: tuple[str, ...] | None = None) -> list[tuple[str, Any]]:
    """(field, bad value) for every declared field of ``cls`` (or the ``only`` ones)."""
    out = []
    for f in fields(cls):
        s = spec_of(f)
        if s is None or (only is not None and f.name not in only):
            continue
        out += [(f.name, v) for v in bad_values(s, f.default)]
    return out


def cases(cls: type, **kw: Any) -> st.SearchStrategy[tuple[str, Any]]:
    """A hypothesis strategy over :func:`field_cases` (shrinks towards the first field's cases)."""
    return st.sampled_from(field_cases(cls, **kw))
