"""The one parameter schema (tawe_engine.schema): every declared field refuses what it must, at
the engine's entry points (the configs themselves, config_with_changes, a live change while
armed), with the field named; live changes only tighten the limits, field by field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tawe_engine.errors import ConfigError
from tawe_engine.pipeline import Pipeline, PipelineConfig, config_with_changes, parameter_catalogue
from tawe_engine.safety import ROM_CEILING_RAD, SafetyLimits
from tawe_engine.schema import specs
from tests.support.bad_values import SECTIONS, cases, field_cases


@pytest.mark.parametrize("section", list(SECTIONS))
def test_every_declared_field_refuses_bad_values_with_its_name(section: str) -> None:
    cls = SECTIONS[section]
    assert field_cases(cls), f"{section}: no declared fields"
    for name, bad in field_cases(cls):
        with pytest.raises(ConfigError) as err:
            config_with_changes(PipelineConfig(), {f"{section}.{name}": bad}, armed=False)
        assert (err.value.field or "").startswith(f"{section}.{name}"), (name, bad, err.value)


@settings(max_examples=150)
@given(case=cases(SafetyLimits))
def test_a_bad_limit_is_refused_live_and_changes_nothing(case: tuple[str, Any]) -> None:
    name, bad = case
    p = Pipeline(PipelineConfig(controller_kind="pd"))
    p.command("arm")
    before = p.config
    with pytest.raises(ConfigError) as err:
        p.update_parameters({f"safety.{name}": bad})
    assert (err.value.field or "").startswith(f"safety.{name}")
    assert p.config is before and p.supervisor.limits is before.safety


def _limits(draw: st.DrawFn) -> SafetyLimits:
    """Random valid limits (inside every declared bound and the ceilings)."""
    (wlo, whi), (rlo, rhi) = ROM_CEILING_RAD
    hard = []
    soft = []
    for lo, hi in ((wlo, whi), (rlo, rhi)):
        h_lo = draw(st.floats(lo, lo + 0.2))
        h_hi = draw(st.floats(hi - 0.2, hi))
        s_lo = draw(st.floats(h_lo + 0.01, h_lo + 0.3))
        s_hi = draw(st.floats(h_hi - 0.3, h_hi - 0.01))
        hard.append((h_lo, h_hi))
        soft.append((s_lo, s_hi))
    return SafetyLimits(
        torque_max_nm=draw(st.floats(0.05, 2.0)),
        current_max_a=draw(st.floats(0.1, 3.2)),
        rom_soft_rad=(soft[0], soft[1]),
        rom_hard_rad=(hard[0], hard[1]),
        velocity_max_rad_s=draw(st.floats(0.5, 24.0)),
        stale_frame_cycles=draw(st.integers(1, 25)),
        corrupt_frame_cycles=draw(st.integers(1, 25)),
        heartbeat_timeout_s=draw(st.floats(0.01, 1.0)),
        overrun_limit=draw(st.integers(1, 50)),
        ramp_s=draw(st.floats(0.0, 30.0)),
    )


limits = st.composite(_limits)


def _tighter_field_by_field(new: SafetyLimits, old: SafetyLimits) -> bool:
    for name, s in specs(SafetyLimits).items():
        a, b = np.asarray(getattr(new, name), float).ravel(), np.asarray(getattr(old, name), float).ravel()
        if s.tighter == "lower" and not np.all(a <= b):
            return False
        if s.tighter == "higher" and not np.all(a >= b):
            return False
        if s.tighter == "inside" and not (np.all(a[0::2] >= b[0::2]) and np.all(a[1::2] <= b[1::2])):
            return False
    return True


@settings(max_examples=120)
@given(old=limits(), new=limits())
def test_a_live_change_is_accepted_exactly_when_every_field_tightens(old: SafetyLimits, new: SafetyLimits) -> None:
    p = Pipeline(PipelineConfig(controller_kind="pd", safety=old))
    p.command("arm")
    change = {f"safety.{k}": v for k, v in new.as_dict().items()}
    if _tighter_field_by_field(new, old):
        p.update_parameters(change)
        assert p.supervisor.limits == new
    else:
        with pytest.raises(ConfigError, match="cannot relax"):
            p.update_parameters(change)
        assert p.supervisor.limits == old


def test_disarmed_any_valid_change_applies_and_frozen_fields_wait() -> None:
    p = Pipeline(PipelineConfig(controller_kind="pd", safety=SafetyLimits(torque_max_nm=1.0)))
    p.update_parameters({"safety.torque_max_nm": 1.5, "safety.ramp_s": 0.2})
    assert p.supervisor.limits.torque_max_nm == 1.5
    p.command("arm")
    with pytest.raises(ConfigError, match=r"wki\.r_sp"):
        p.update_parameters({"wki.r_sp": 2.0})
    with pytest.raises(ConfigError, match=r"controller\.p_lower"):
        p.update_parameters({"controller.p_lower": [0.0]})
    p.update_parameters({"controller.k_chi": [0.3, 0.3]})  # live
    assert p.config.control.k_chi == (0.3, 0.3)


def test_values_are_normalized_and_counts_are_integers() -> None:
    lim = SafetyLimits(rom_soft_rad=[[-1.0, 1.0], [-0.5, 0.4]], stale_frame_cycles=np.int64(4))  # type: ignore[arg-type]
    assert lim.rom_soft_rad == ((-1.0, 1.0), (-0.5, 0.4)) and type(lim.stale_frame_cycles) is int
    for bad in (3.0, 2.5, True, math.nan):
        with pytest.raises(ConfigError, match=r"safety\.stale_frame_cycles"):
            SafetyLimits(stale_frame_cycles=bad)  # type: ignore[arg-type]


def test_the_catalogue_carries_each_declaration() -> None:
    cat = {c["key"]: c for c in parameter_catalogue(PipelineConfig())}
    t = cat["safety.torque_max_nm"]
    assert (t["unit"], t["maximum"], t["exclusive_minimum"], t["tighter"], t["live"]) == ("N·m", 2.0, True, "lower", True)
    assert cat["safety.overrun_limit"]["kind"] == "int" and cat["safety.overrun_limit"]["maximum"] == 50
    assert cat["safety.rom_hard_rad"]["shape"] == [2, 2]
    assert cat["controller.k_chi"]["live"] is True and cat["wki.r_sp"]["live"] is False
    assert cat["controller.kind"]["choices"] == ["off", "pd", "smc", "iorac", "transparent", "servo_position"]
    # every declared field is in the catalogue, and nothing undeclared is
    declared = {f"{sec}.{n}" for sec, cls in SECTIONS.items() for n in specs(cls)}
    assert set(cat) == declared | {"controller.kind", "vme.kind"}
