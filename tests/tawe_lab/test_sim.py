"""tawe_lab.sim: the engine built from a scenario runs at the scenario's control rate and knows only
the published device, whatever the simulated subject is."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from tawe_engine.params import TaweParams
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import NOMINAL_WRIST_MODEL, build_simulation, pipeline_config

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


MISMATCH = {
    "d_a1_m": [0.009, 0.082, -0.035],  # the straps about a centimetre off
    "d_a2_m": [0.0, 0.075, 0.012],
    "hand_mass_kg": 0.92,
    "hand_inertia_kgm2": [0.0021, 0.0, 0.0, 0.0017, 0.0, 0.0011],
    "wrist_damping_nms": 0.3,
}


@pytest.mark.parametrize("wrist", ["fwtr", "ellipsoidal"])
def test_subject_overrides_change_the_plant_only(wrist: str) -> None:
    """docs/scenario.md: the engine starts from the published device and the nominal hand and
    wrist model whatever the [subject] says; the simulated plant is the subject."""
    data = tomllib.loads((EXAMPLES / "active_fixed.toml").read_text(encoding="utf-8"))
    nominal = parse_scenario(data)
    data["subject"].update(MISMATCH, wrist_model=wrist)
    if wrist == "ellipsoidal":
        data["subject"]["ellipsoid_radii_m"] = [0.035, 0.018, 0.03]
    other = parse_scenario(data)
    assert pipeline_config(build_simulation(other)) == pipeline_config(build_simulation(nominal))
    cfg = pipeline_config(build_simulation(other))
    assert cfg.wrist_model == NOMINAL_WRIST_MODEL == "frtw" and cfg.wki.c_xi_0 == 1.0
    assert cfg.params.l11 == TaweParams().l11 and cfg.params.l12 == TaweParams().l12
    assert cfg.params.bodies == TaweParams().bodies  # the nominal hand among them
    # ... while the plant is the subject's
    plant = build_simulation(other).plant
    assert plant.params.l11 == tuple(MISMATCH["d_a1_m"]) and plant.params.l12 == tuple(MISMATCH["d_a2_m"])
    hand = next(b for b in plant.params.bodies if b.name == "hand")
    assert hand.mass == MISMATCH["hand_mass_kg"] and hand.inertia == tuple(MISMATCH["hand_inertia_kgm2"])
    assert plant.wrist.kind == wrist
    # known kinematics (sec. 4.4.2) is the one exception: the subject's geometry and wrist model
    data["estimation"] = {"kinematics": "known"}
    known = pipeline_config(build_simulation(parse_scenario(data)))
    assert known.wrist_model == wrist and known.params.l11 == tuple(MISMATCH["d_a1_m"]) and not known.wki_adapt
    # a wrist model named for the controller is the controller's
    data["estimation"] = {}
    data["controller"]["wrist_model"] = "fwtr"
    assert pipeline_config(parse_scenario(data)).wrist_model == "fwtr"


@pytest.mark.slow
def test_the_shaped_feedback_is_quiet_and_keeps_the_suppression() -> None:
    """docs/control.md "Shaping the feedback": the same subject and tremor as active_fixed.toml,
    20 s; the shaped loop passes under a third of the text's servo torque above 15 Hz and
    removes at least as much of the tremor band's power (measured: 0.041 against 0.152 N·m,
    94.3 / 92.3 % against 90.8 / 90.5 %)."""
    from tawe_lab.sim import run_simulation

    out = {}
    for name in ("active_fixed.toml", "shaped_fixed.toml"):
        data = tomllib.loads((EXAMPLES / name).read_text(encoding="utf-8"))
        data["run"]["duration_s"] = 20.0
        out[name] = run_simulation(parse_scenario(data)).summary
    text, shaped = out["active_fixed.toml"], out["shaped_fixed.toml"]
    assert shaped["u_exo_hf_rms_nm"] <= 0.05 < text["u_exo_hf_rms_nm"] / 3
    for dof in ("wfe", "rud"):
        assert shaped["tremor_power_reduction"][dof] >= 0.9
        assert shaped["tremor_power_reduction"][dof] >= text["tremor_power_reduction"][dof] - 0.005
    assert shaped["max_abs_u_exo_nm"] < text["max_abs_u_exo_nm"]
    assert not shaped["trips"]
