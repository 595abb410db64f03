"""``/scenarios``: the shipped example scenarios and the scenario JSON schema (the dashboard's
new-run form is derived from it; validation is the same as for ``POST /runs``)."""

from __future__ import annotations

import tomllib
from typing import Any

from fastapi import APIRouter

from server.deps import Viewer
from tawe_lab.example_scenarios import example_names, example_text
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


@router.get("/schema")
def schema(_: Viewer) -> dict[str, object]:
    return scenario_json_schema()
