"""The safety supervisor (tawe_engine.safety) and the engine state machine."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tawe_engine.errors import ConfigError
from tawe_engine.safety import (
    HARD_TORQUE_CEILING_NM,
    XM430_CURRENT_CEILING_A,
    XM430_VELOCITY_CEILING_RAD_S,
    XM430_W350_TORQUE_CONSTANT_NM_A,
    SafetyLimits,
    SafetySupervisor,
)
from tawe_engine.states import ENGINE_TRANSITIONS, EngineState, IllegalTransition, StateMachine

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
anything = st.floats(allow_nan=True, allow_infinity=True)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow of absurd inputs is part of the test
@settings(max_examples=400, deadline=None)
@given(
    u=st.lists(anything, min_size=2, max_size=2),
    J=st.lists(finite, min_size=4, max_size=4),
    y=st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=2),
    ramp=st.floats(0.0, 1.0),
    tmax=st.floats(0.01, HARD_TORQUE_CEILING_NM),
)
def test_torque_ceiling_is_never_exceeded(u: list[float], J: list[float], y: list[float], ramp: float, tmax: float) -> None:
    sup = SafetySupervisor(SafetyLimits(torque_max_nm=tmax))
    out = np.zeros(2)
    ok = sup.limit(np.array(u), np.array(J).reshape(2, 2), np.array(y), ramp, out)
    assert np.all(np.isfinite(out))
    assert np.max(np.abs(out)) <= tmax
    if not all(math.isfinite(v) for v in u):
        assert not ok and np.all(out == 0.0)


def test_ceiling_keeps_the_direction_and_ramp_scales() -> None:
    sup = SafetySupervisor(SafetyLimits(torque_max_nm=1.0))
    out = np.zeros(2)
    sup.limit(np.array([3.0, -1.5]), np.eye(2), np.zeros(2), 1.0, out)
    np.testing.assert_allclose(out, [1.0, -0.5])
    sup.limit(np.array([0.4, 0.2]), np.eye(2), np.zeros(2), 0.5, out)
    np.testing.assert_allclose(out, [0.2, 0.1])
    r = [sup.ramp_factor(t) for t in np.linspace(-0.1, 1.2, 50)]
    assert r[0] == 0.0 and r[-1] == 1.0 and all(b >= a for a, b in itertools.pairwise(r))


def test_soft_rom_removes_only_the_outward_push() -> None:
    lim = SafetyLimits()
    sup = SafetySupervisor(lim)
    J = np.array([[-0.23, 0.48], [0.67, 0.31]])  # TAWE's J_u at the neutral pose
    y = np.array([lim.rom_soft_rad[0][1] + 0.01, 0.0])  # beyond the soft WFE upper limit
    out = np.zeros(2)
    u_y_out = np.array([0.3, 0.1])  # pushes WFE further out
    sup.limit(np.linalg.solve(J.T, u_y_out), J, y, 1.0, out)
    np.testing.assert_allclose(J.T @ out, [0.0, 0.1], atol=1e-12)
    u_y_in = np.array([-0.3, 0.1])  # pushes back inside: untouched
    sup.limit(np.linalg.solve(J.T, u_y_in), J, y, 1.0, out)
    np.testing.assert_allclose(J.T @ out, u_y_in, atol=1e-12)


def test_trips_name_their_cause() -> None:
    lim = SafetyLimits()
    sup = SafetySupervisor(lim)
    nan2 = np.full(2, np.nan)
    z = np.zeros(2)
    assert sup.check(z, z, nan2, 0, 0.0, 0) is None
    assert sup.check(np.array([1.6, 0.0]), z, nan2, 0, 0.0, 0)[0] == "rom_hard"  # type: ignore[index]
    assert sup.check(z, np.array([0.0, 11.0]), nan2, 0, 0.0, 0)[0] == "velocity"  # type: ignore[index]
    assert sup.check(z, z, np.array([0.1, 2.5]), 0, 0.0, 0)[0] == "current_limit"  # type: ignore[index]
    assert sup.check(z, z, nan2, 0x04, 0.0, 0)[0] == "hardware_error"  # type: ignore[index]
    assert sup.check(z, z, nan2, 0, 0.15, 0)[0] == "heartbeat"  # type: ignore[index]
    assert sup.check(z, z, nan2, 0, 0.0, lim.overrun_limit)[0] == "deadline_overrun"  # type: ignore[index]
    results = [sup.check_frame(False, True) for _ in range(lim.stale_frame_cycles)]
    assert results[:-1] == [None] * (lim.stale_frame_cycles - 1) and results[-1][0] == "stale_frame"  # type: ignore[index]
    sup.reset_watchdogs()
    results = [sup.check_frame(True, False) for _ in range(lim.corrupt_frame_cycles)]
    assert results[-1][0] == "corrupt_frame"  # type: ignore[index]


def test_limits_validate_and_compare() -> None:
    with pytest.raises(ConfigError, match="torque_max_nm"):
        SafetyLimits(torque_max_nm=2.5)
    with pytest.raises(ConfigError, match="rom_soft_rad"):
        SafetyLimits(rom_soft_rad=((-2.0, 1.0), (-0.5, 0.4)))
    base = SafetyLimits()
    assert SafetyLimits(torque_max_nm=1.0).relaxed_fields(base) == []
    assert base.relaxed_fields(SafetyLimits(torque_max_nm=1.0)) == ["torque_max_nm"]
    narrow = SafetyLimits(rom_hard_rad=((-1.4, 1.4), (-0.7, 0.5)))
    assert base.relaxed_fields(narrow) == ["rom_hard_rad"] and narrow.relaxed_fields(base) == []
    assert SafetyLimits(ramp_s=0.5).relaxed_fields(base) == ["ramp_s"]  # a shorter ramp-in is not tighter
    assert SafetyLimits(ramp_s=2.0).relaxed_fields(base) == []
    # a hard range of motion beyond the workspace (Fig. 2.8) is refused, whatever the soft one
    with pytest.raises(ConfigError, match=r"rom_hard_rad\[0\]"):
        SafetyLimits(rom_hard_rad=((-1.6, 1.6), (-0.8, 0.6)))
    with pytest.raises(ConfigError, match=r"rom_hard_rad\[1\]: DOF 1 \(RUD\): must lie within the workspace -45°…30°"):
        SafetyLimits(rom_hard_rad=((-1.4, 1.4), (-0.7, 0.6)))


def test_the_ceilings_are_the_hardware_ones() -> None:
    """The XM430's register ranges and the linear torque model of devices/dxl/control_table.py."""
    from devices.dxl.control_table import CURRENT_UNIT_A, MODELS, VELOCITY_UNIT_RAD_S

    w350 = MODELS[1020]
    assert XM430_CURRENT_CEILING_A == pytest.approx(w350.current_limit_max * CURRENT_UNIT_A, rel=1e-12)
    assert XM430_VELOCITY_CEILING_RAD_S == pytest.approx(1023 * VELOCITY_UNIT_RAD_S, rel=1e-12)
    assert XM430_W350_TORQUE_CONSTANT_NM_A == w350.torque_constant_nm_per_a


def test_every_check_fails_closed() -> None:
    """A NaN where a number is compared with a limit trips; a NaN current is "no reading" for
    fewer than stale_frame_cycles cycles with torque on, and then trips."""
    lim = SafetyLimits()
    nan, z, nan2 = math.nan, np.zeros(2), np.full(2, np.nan)
    assert SafetySupervisor(lim).check(z, z, z, 0, nan, 0)[0] == "heartbeat"  # type: ignore[index]
    assert SafetySupervisor(lim).check(np.array([nan, 0.0]), z, z, 0, 0.0, 0)[0] == "rom_hard"  # type: ignore[index]
    assert SafetySupervisor(lim).check(z, np.array([0.0, nan]), z, 0, 0.0, 0)[0] == "velocity"  # type: ignore[index]
    assert SafetySupervisor(lim).check(z, z, np.array([np.inf, 0.0]), 0, 0.0, 0)[0] == "current_limit"  # type: ignore[index]
    sup = SafetySupervisor(lim)
    got = [sup.check(z, z, nan2, 0, 0.0, 0, torque_enabled=True) for _ in range(lim.stale_frame_cycles)]
    assert got[:-1] == [None] * (lim.stale_frame_cycles - 1)
    assert got[-1] is not None and got[-1][0] == "current_unknown"
    assert got[-1][1]["cycles_without_reading"] == float(lim.stale_frame_cycles)
    sup = SafetySupervisor(lim)
    assert all(
        sup.check(z, z, nan2, 0, 0.0, 0, torque_enabled=False) is None for _ in range(50)
    )  # torque off: no reading is fine
    out = np.zeros(2)
    assert SafetySupervisor(lim).limit(np.array([0.5, 0.5]), np.eye(2), z, nan, out) and np.all(out == 0.0)  # NaN ramp: nothing


def test_measured_torque_beyond_the_ceiling_trips() -> None:
    """Servo-position mode: the servos' own loop makes the force; |I| k_t above torque_max_nm
    (+10 %) trips, below it does not."""
    lim = SafetyLimits(torque_max_nm=0.5, current_max_a=3.0)
    kt = XM430_W350_TORQUE_CONSTANT_NM_A
    z = np.zeros(2)
    assert SafetySupervisor(lim).check(z, z, np.array([0.5 / kt, 0.0]), 0, 0.0, 0) is None
    trip = SafetySupervisor(lim).check(z, z, np.array([0.0, -0.6 / kt]), 0, 0.0, 0)
    assert trip is not None and trip[0] == "torque_limit" and trip[1]["motor"] == 1.0
    assert trip[1]["torque_nm"] == pytest.approx(0.6)


def test_engine_state_machine() -> None:
    sm = StateMachine(EngineState.IDLE, ENGINE_TRANSITIONS, "engine")
    with pytest.raises(IllegalTransition, match="cannot start while idle; allowed now: arm, estop"):
        sm.fire("start")
    assert sm.fire("arm") is EngineState.ARMED and sm.state.torque_enabled
    assert sm.fire("start") is EngineState.RUNNING
    assert sm.fire("estop") is EngineState.ESTOP and not sm.state.torque_enabled
    for cmd in ("arm", "start", "stop", "disarm"):
        with pytest.raises(IllegalTransition):
            sm.fire(cmd)
    assert sm.fire("clear_estop") is EngineState.IDLE
    with pytest.raises(IllegalTransition, match="unknown"):
        sm.fire("launch")
