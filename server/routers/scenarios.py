"""``/scenarios``: the shipped example scenarios, the scripted protocols and the scenario JSON schema (the dashboard's
new-run form is derived from it; validation is the same as for ``POST /runs``)."""

from __future__ import annotations

import tomllib
from typing import Annotated, Any

from fastapi import APIRouter, Query

from server.deps import Viewer
from tawe_lab.example_scenarios import example_names, example_text
from tawe_lab.protocols import MAX_PAIRS, block_design
from tawe_lab.scenario import scenario_json_schema

router = APIRouter(prefix="/scenarios", tags=["scenarios"])


@router.get("/examples")
def examples(_: Viewer) -> list[dict[str, Any]]:
    """``[{"name", "description", "scenario"}]``, one per ``examples/*.toml``."""
    out = []
    for name in example_names():
        text = example_text(name)
        first = next((ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#")), "")
        out.append({"name": name.removesuffix(".toml"), "description": first, "scenario": tomllib.loads(text)})
    return out


@router.get("/protocols")
def protocols(
    _: Viewer,
    block_s: Annotated[float, Query(ge=5.0, le=600.0, description="length of each block")] = 20.0,
    pairs: Annotated[int, Query(ge=1, le=MAX_PAIRS, description="passive-active block pairs after the off block")] = 2,
) -> list[dict[str, Any]]:
    """The scripted protocols the dashboard can run (``tawe_lab.protocols``), each a list of
    blocks with the scenario of each."""
    return [block_design(block_s, pairs=pairs)]


@router.get("/schema")
def schema(_: Viewer) -> dict[str, object]:
    return scenario_json_schema()
