"""One schema for every engine parameter (DESIGN.md §6: "limits are data with one schema").

Each field of an engine config dataclass that a scenario, a parameter set, a safety-limits
version or a live change can set is declared with :func:`param`: its default, unit, bounds,
integer-ness, shape (scalar, one value per DOF, a (lower, upper) pair per DOF), whether it may
change while torque is enabled, which direction is *safer* (for the "only tighter while armed"
rule), a one-line doc and its equation. Everything else is generated from that declaration:

- the validation (:func:`check_fields`, called first in each config's ``__post_init__``):
  finite, in bounds, counts integral, the right number of entries; values are normalized to
  tuples of floats / ints so a JSON list and a TOML array give the same config;
- the live-change rule (:func:`relaxed_fields`), judged field by field, NaN counting as relaxed;
- the parameter catalogue (:func:`catalogue`) that the service serves and the dashboard's forms
  are built from;
- the scenario's engine sections, which ``tawe_lab.config_schema`` builds from :func:`specs`
  (so ``docs/scenario.schema.json`` carries the same bounds and docs).

Cross-field rules (soft inside hard range of motion, c_R1 ≥ 2 for IO-RAC, ...) stay in each
config's ``__post_init__``, after :func:`check_fields`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import Field, dataclass, field, fields
from typing import Any, Literal

from tawe_engine.errors import ConfigError

__all__ = ["Spec", "catalogue", "check_fields", "param", "relaxed_fields", "spec_of", "specs"]

Kind = Literal["float", "int", "bool", "str"]
Tighter = Literal["lower", "higher", "inside"]


@dataclass(frozen=True)
class Spec:
    """What one parameter is. ``shape``: () a scalar, (n,) n values, (n, 2) a (lower, upper)
    pair for each of n DOFs, (-1,) any length (the config checks lengths against each other); ``nullable``: None means "derived"
    (the doc says from what). Bounds apply to every element; ``lo_open``/``hi_open`` make them
    strict. ``tighter``: "lower" (a smaller value is safer), "higher" (larger is safer), "inside"
    (a range that shrinks is safer); None where the field is not a safety limit."""

    unit: str
    doc: str
    kind: Kind = "float"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    shape: tuple[int, ...] = ()
    live: bool = False
    tighter: Tighter | None = None
    eq: str = ""
    nullable: bool = False
    choices: tuple[str, ...] = ()

    def bounds_text(self) -> str:
        lo = "" if self.lo is None else f"{self.lo:g} {'<' if self.lo_open else '≤'} "
        hi = "" if self.hi is None else f" {'<' if self.hi_open else '≤'} {self.hi:g}"
        return f"{lo}x{hi}" if lo or hi else ""


def param(
    default: Any,
    *,
    unit: str,
    doc: str,
    kind: Kind | None = None,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    shape: tuple[int, ...] = (),
    live: bool = False,
    tighter: Tighter | None = None,
    eq: str = "",
    nullable: bool = False,
    choices: tuple[str, ...] = (),
) -> Any:
    """A dataclass field carrying its :class:`Spec` (``kind`` defaults from the default's type)."""
    if kind is None:
        sample: Any = default
        while isinstance(sample, tuple) and sample:
            sample = sample[0]
        kind = "bool" if isinstance(sample, bool) else "str" if isinstance(sample, str) else "float"
    spec = Spec(
        unit=unit, doc=doc, kind=kind, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, shape=shape, live=live,
        tighter=tighter, eq=eq, nullable=nullable, choices=choices,
    )  # fmt: skip
    return field(default=default, metadata={"spec": spec})


def spec_of(f: Field[Any]) -> Spec | None:
    s = f.metadata.get("spec")
    return s if isinstance(s, Spec) else None


def specs(obj_or_cls: Any) -> dict[str, Spec]:
    """{field name: Spec} of a config dataclass (instance or class), in declaration order."""
    return {f.name: s for f in fields(obj_or_cls) if (s := spec_of(f)) is not None}


def _scalar(v: Any, s: Spec, where: str) -> Any:
    if s.kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError("must be true or false", field=where)
        return v
    if s.kind == "str":
        if not isinstance(v, str):
            raise ConfigError("must be a string", field=where)
        if s.choices and v not in s.choices:
            raise ConfigError(f"must be one of {', '.join(s.choices)}", field=where)
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise ConfigError("must be a number", field=where)
    if s.kind == "int" and not isinstance(v, numbers.Integral):
        raise ConfigError("must be a whole number (a count), written without a decimal point", field=where)
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError("must be a finite number (NaN and infinity are refused)", field=where)
    out: float | int = int(v) if isinstance(v, numbers.Integral) and s.kind == "int" else x
    if s.lo is not None and (x <= s.lo if s.lo_open else x < s.lo):
        raise ConfigError(f"must be {'>' if s.lo_open else '≥'} {s.lo:g} {s.unit}".rstrip(), field=where)
    if s.hi is not None and (x >= s.hi if s.hi_open else x > s.hi):
        raise ConfigError(f"must be {'<' if s.hi_open else '≤'} {s.hi:g} {s.unit}".rstrip(), field=where)
    return out


def _normalize(v: Any, s: Spec, shape: tuple[int, ...], where: str) -> Any:
    if not shape:
        return _scalar(v, s, where)
    if isinstance(v, str | bytes) or not hasattr(v, "__len__") or not hasattr(v, "__iter__"):
        raise ConfigError(f"must be a list ({_shape_text(shape)})", field=where)
    items = list(v)
    n = shape[0]
    if n != -1 and len(items) != n:
        raise ConfigError(f"needs {_shape_text(shape)}, got {len(items)} entries", field=where)
    return tuple(_normalize(x, s, shape[1:], f"{where}[{k}]") for k, x in enumerate(items))


def _shape_text(shape: tuple[int, ...]) -> str:
    if shape == (-1,):
        return "a list of values"
    if len(shape) == 1:
        return f"{shape[0]} values"
    if len(shape) == 2 and shape[1] == 2:
        return f"{shape[0]} (lower, upper) pairs"
    return " × ".join(str(n) for n in shape) + " values"


def check_fields(obj: Any, section: str) -> None:
    """Validate and normalize every declared field of the frozen dataclass ``obj`` in place;
    raises :class:`ConfigError` naming ``section.field`` (and the element, ``[k]``)."""
    for name, s in specs(obj).items():
        where = f"{section}.{name}"
        v = getattr(obj, name)
        if v is None:
            if not s.nullable:
                raise ConfigError("is required", field=where)
            continue
        object.__setattr__(obj, name, _normalize(v, s, s.shape, where))


def _flat(v: Any) -> list[float]:
    if isinstance(v, tuple | list):
        return [x for e in v for x in _flat(e)]
    return [float(v)]


def relaxed_fields(new: Any, old: Any) -> list[str]:
    """Names of the safety fields (``tighter`` set) in which ``new`` is not at least as tight as
    ``old``. Judged element by element; anything not comparable (NaN) counts as relaxed."""
    out = []
    for name, s in specs(old).items():
        if s.tighter is None:
            continue
        fa, fb = _flat(getattr(new, name)), _flat(getattr(old, name))
        if s.tighter == "inside":  # [lo, hi] pairs: the lower bound may rise, the upper may fall
            tight = [(x >= y) if k % 2 == 0 else (x <= y) for k, (x, y) in enumerate(zip(fa, fb))]
        else:
            tight = [(x <= y) if s.tighter == "lower" else (x >= y) for x, y in zip(fa, fb)]
        if len(fa) != len(fb) or not all(tight):
            out.append(name)
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v.item() if hasattr(v, "item") else v


def catalogue(obj: Any, section: str, *, live_override: bool | None = None) -> list[dict[str, Any]]:
    """One entry per declared field: key, value (in ``obj``), unit, doc, kind, bounds, shape,
    live, tighter, eq. ``live_override`` forces ``live`` (safety limits: always, only tighter)."""
    out = []
    for name, s in specs(obj).items():
        out.append(
            {
                "key": f"{section}.{name}",
                "value": _plain(getattr(obj, name)),
                "unit": s.unit,
                "doc": s.doc,
                "kind": s.kind,
                "minimum": s.lo,
                "maximum": s.hi,
                "exclusive_minimum": s.lo_open,
                "exclusive_maximum": s.hi_open,
                "shape": list(s.shape),
                "nullable": s.nullable,
                "choices": list(s.choices),
                "live": s.live if live_override is None else live_override,
                "tighter": s.tighter,
                "eq": s.eq,
            }
        )
    return out
