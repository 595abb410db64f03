"""A batch study's specification (``tawe study SPEC.toml``, docs/studies.md): a base scenario,
fixed overrides and axes over any scenario key, expanded into cases.

::

    [study]
    name = "hand-and-tremor"       # names the output files: [a-z0-9_-], 1-64 characters
    base = "active_fixed"          # a shipped example, or a scenario file relative to the spec
    duration_s = 20.0              # optional: every case's [run].duration_s
    sampling = "grid"              # "grid": every combination; "random": n_cases seeded draws
    n_cases = 16                   # random only
    seed = 7                       # random only: the draw of the cases

    [set]                          # optional: the same override in every case
    "controller.gamma_inv_bmflc" = 0.8

    [axes]                         # dotted scenario keys; list items by index (tremor.0.freq_hz)
    "subject.hand_mass_kg" = [0.35, 0.5]         # grid or random: these values
    "tremor.0.freq_hz" = { low = 3.0, high = 12.0 }   # random only: uniform (log = true: log-uniform)

Every case is validated as a scenario before anything runs, so a misspelt key or a value out of
range is an error naming the case and the key. A case's identity (``case_id``) is a hash of its
whole scenario, so re-running a spec finds the cases already done even when axes are reordered,
and a changed base or ``[set]`` makes new cases.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from tawe_engine.errors import ConfigError
from tawe_lab.config_schema import StrictSection
from tawe_lab.example_scenarios import example_names, load_example
from tawe_lab.scenario import parse_scenario

__all__ = ["Case", "StudySpec", "expand", "load_spec", "parse_spec", "set_key"]

MAX_CASES = 100_000


class Range(StrictSection):
    """A random axis: uniform on [low, high] (log-uniform with ``log``)."""

    low: Annotated[float, Field(allow_inf_nan=False)]
    high: Annotated[float, Field(allow_inf_nan=False)]
    log: bool = False

    @model_validator(mode="after")
    def _order(self) -> Range:
        if not self.low < self.high:
            raise ValueError("needs low < high")
        if self.log and self.low <= 0:
            raise ValueError("a log-uniform range needs low > 0")
        return self


class StudySection(StrictSection):
    name: Annotated[str, Field(pattern=r"^[a-z0-9_-]{1,64}$")]
    base: Annotated[str, Field(min_length=1)]
    duration_s: Annotated[float | None, Field(gt=0.0, le=7200.0, allow_inf_nan=False)] = None
    sampling: Literal["grid", "random"] = "grid"
    n_cases: Annotated[int | None, Field(ge=1, le=MAX_CASES)] = None
    seed: Annotated[int, Field(ge=0)] = 0

    @model_validator(mode="after")
    def _random(self) -> StudySection:
        if self.sampling == "random" and self.n_cases is None:
            raise ValueError("random sampling needs n_cases")
        if self.sampling == "grid" and self.n_cases is not None:
            raise ValueError("n_cases is for random sampling (a grid has every combination)")
        return self


class StudySpec(StrictSection):
    study: StudySection
    set: dict[str, Any] = Field(default_factory=dict)
    axes: dict[str, list[Any] | Range]

    @model_validator(mode="after")
    def _axes(self) -> StudySpec:
        if not self.axes:
            raise ValueError("[axes] needs at least one key")
        for key, ax in self.axes.items():
            if isinstance(ax, list) and not ax:
                raise ValueError(f"axis {key!r} has no values")
            if isinstance(ax, Range) and self.study.sampling == "grid":
                raise ValueError(f"axis {key!r}: a range needs sampling = 'random' (a grid takes a list of values)")
        clash = set(self.axes) & set(self.set)
        if clash:
            raise ValueError(f"keys both in [set] and [axes]: {', '.join(sorted(clash))}")
        return self


@dataclass(frozen=True)
class Case:
    """One case: its index in the spec's order, its axis values and its whole scenario."""

    index: int
    case_id: str
    inputs: dict[str, Any]
    scenario: dict[str, Any]

    @property
    def seed(self) -> int:
        return int(self.scenario.get("run", {}).get("seed", 0))


def parse_spec(data: dict[str, Any], source: str = "study") -> StudySpec:
    try:
        return StudySpec.model_validate(data)
    except ValidationError as err:
        lines = [f"{source}: invalid study"]
        for e in err.errors():
            loc = ".".join(str(p) for p in e["loc"]) or "(root)"
            msg = "unknown key (see docs/studies.md)" if e["type"] == "extra_forbidden" else e["msg"]
            lines.append(f"  {loc}: {msg}")
        raise ConfigError("\n".join(lines)) from None


def load_spec(path: str | Path) -> tuple[StudySpec, dict[str, Any]]:
    """Read a spec file; (spec, the base scenario as a mapping)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read study file: {err.strerror}", field=str(p)) from None
    return spec_from_text(text, str(p), p.parent)


def spec_from_text(text: str, source: str, root: Path) -> tuple[StudySpec, dict[str, Any]]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    spec = parse_spec(data, source)
    return spec, base_scenario(spec.study.base, root)


def base_scenario(base: str, root: Path) -> dict[str, Any]:
    """A shipped example by name (with or without .toml), else a TOML file relative to ``root``."""
    name = base if base.endswith(".toml") else f"{base}.toml"
    if "/" not in base and name in example_names():
        return load_example(name)
    p = root / base
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(
            f"base {base!r}: neither a shipped example ({', '.join(example_names())}) nor a readable file: {err.strerror}",
            field="study.base",
        ) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"base {p}: not valid TOML: {err}", field="study.base") from None


def set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key in a scenario mapping: tables are created as needed, list items are
    addressed by index (``tremor.0.freq_hz``) and must exist."""
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(f"{key!r}: not a dotted key", field=key)
    node: Any = data
    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"{key!r}: {'.'.join(parts[:k]) or '(root)'} has {len(node)} items, no item {part}", field=key)
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                node = node.setdefault(part, {})
        else:
            raise ConfigError(f"{key!r}: {'.'.join(parts[:k])} is a value, not a table or list", field=key)


def case_id(scenario: dict[str, Any]) -> str:
    text = json.dumps(scenario, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _draw(ax: list[Any] | Range, rng: np.random.Generator) -> Any:
    if isinstance(ax, list):
        return copy.deepcopy(ax[int(rng.integers(len(ax)))])
    if ax.log:
        return float(math.exp(rng.uniform(math.log(ax.low), math.log(ax.high))))
    return float(rng.uniform(ax.low, ax.high))


def _points(spec: StudySpec) -> list[dict[str, Any]]:
    keys = list(spec.axes)
    if spec.study.sampling == "grid":
        lists: list[list[Any]] = [ax for ax in spec.axes.values() if isinstance(ax, list)]
        n = math.prod(len(v) for v in lists)
        if n > MAX_CASES:
            raise ConfigError(f"the grid has {n} cases, more than {MAX_CASES}", field="axes")
        return [dict(zip(keys, copy.deepcopy(combo), strict=True)) for combo in itertools.product(*lists)]
    rng = np.random.default_rng(spec.study.seed)
    return [{k: _draw(spec.axes[k], rng) for k in keys} for _ in range(spec.study.n_cases or 0)]


def expand(spec: StudySpec, base: dict[str, Any]) -> list[Case]:
    """Every case of the spec, each validated as a scenario (ConfigError naming the case)."""
    fixed = copy.deepcopy(base)
    if spec.study.duration_s is not None:
        set_key(fixed, "run.duration_s", spec.study.duration_s)
    for k, v in spec.set.items():
        set_key(fixed, k, v)
    cases = []
    for i, point in enumerate(_points(spec)):
        sc = copy.deepcopy(fixed)
        for k, v in point.items():
            set_key(sc, k, v)
        parse_scenario(sc, f"case {i} ({', '.join(f'{k}={v}' for k, v in point.items())})")
        cases.append(Case(i, case_id(sc), point, sc))
    return cases
