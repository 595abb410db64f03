"""tawe_lab.sim: the engine built from a scenario runs at the scenario's control rate."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import pipeline_config

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("rate_hz", [125.0, 250.0, 500.0])
@pytest.mark.parametrize("example", ["passive.toml", "active_fixed.toml"])
def test_every_stage_runs_at_the_control_rate(example: str, rate_hz: float) -> None:
    """Every rate-dependent stage takes [run] control_rate_hz (the servo reference planner did not,
    so any rate but 250 Hz was refused at start)."""
    data = tomllib.loads((EXAMPLES / example).read_text(encoding="utf-8"))
    data["run"]["control_rate_hz"] = rate_hz
    cfg = pipeline_config(parse_scenario(data))  # validates every sub-rate against the cycle rate
    assert cfg.rate_hz == rate_hz
    for sub in (cfg.wki, cfg.reference, cfg.servo_reference, cfg.tilt):
        assert sub.rate_hz == rate_hz
    assert cfg.control.dt == pytest.approx(1.0 / rate_hz)
