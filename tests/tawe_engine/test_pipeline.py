"""The 250 Hz pipeline on the simulated plant, lock-step: gating, trips, parameter updates,
determinism (tawe_engine.pipeline, tawe_engine.runtime.engine)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tawe_engine.errors import ConfigError, DeviceFault
from tawe_engine.estimation.rho_observer import RhoObserver
from tawe_engine.runtime.engine import Engine, run_headless
from tawe_engine.states import EngineState, IllegalTransition
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_engine, build_simulation

SL = TELEMETRY.slices
ROOT = Path(__file__).resolve().parents[2]


def scenario(**controller: Any) -> dict[str, Any]:
    return {
        "run": {"duration_s": 6.0, "seed": 3},
        "voluntary": {"amplitude_rad": [0.4, 0.2], "freq_hz": [[0.3, 0.4], [0.25, 0.35]]},
        "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.12}, {"dof": "rud", "freq_hz": 4.2, "amplitude_nm": 0.06}],
        "controller": {"kind": "iorac", "exo_on_s": 0.5, **controller},
        "noise": {"encoder": True, "imu": True},
    }


def engine(start: bool = True, **controller: Any) -> Engine:
    eng = build_engine(build_simulation(parse_scenario(scenario(**controller))))
    if start:
        eng.start()  # devices configured (run_headless does this itself)
    return eng


def running(eng: Engine, n_warm: int = 5) -> None:
    """Step until the WKI has run, then arm and start."""
    for _ in range(n_warm):
        eng.step(eng.pipeline.dt)
    eng.pipeline.command("arm")
    eng.pipeline.command("start")


@pytest.mark.cross_cpu
def test_determinism_same_seed_same_telemetry() -> None:
    sched = {1: [("command", "arm")], 100: [("command", "start")], 600: [("marker", "m")]}
    a = run_headless(engine(False, active=True), 900, schedule=sched)
    b = run_headless(engine(False, active=True), 900, schedule=sched)
    keep = np.ones(TELEMETRY.width, bool)
    keep[SL["compute_s"]] = False  # wall-clock time, the one channel that may differ
    np.testing.assert_array_equal(a.rows[:, keep], b.rows[:, keep])
    assert a.events == b.events
    assert np.max(np.abs(a.channels()["u_out_nm"])) > 0.05  # the controller did act


def test_hard_rom_breach_disables_torque_within_one_cycle() -> None:
    """Narrow hard limits (±0.2 rad WFE) that the 0.4 rad voluntary motion crosses."""
    eng = engine()
    eng.pipeline.update_parameters(
        {"safety.rom_soft_rad": [[-0.15, 0.15], [-0.6, 0.4]], "safety.rom_hard_rad": [[-0.2, 0.2], [-0.78, 0.52]]}
    )
    for _ in range(2500):  # wait until the wrist is inside the narrow limits, then arm
        if abs(eng.step(eng.pipeline.dt)[SL["rho_rad"]][0]) < 0.1:
            break
    eng.pipeline.command("arm")
    eng.pipeline.command("start")
    for _ in range(2500):
        row = eng.step(eng.pipeline.dt).copy()
        y = row[SL["rho_rad"]]
        if abs(y[0]) > 0.2:
            break
    else:
        pytest.fail("the motion never crossed the hard limit")
    assert row[SL["engine_state"]][0] == EngineState.ESTOP.value
    assert row[SL["torque_enabled"]][0] == 0.0 and np.all(row[SL["u_out_nm"]] == 0.0)
    assert eng.servos.state.value == "inactive"  # the device followed in the same cycle
    trip = next(e for e in eng.pipeline.events if e.kind == "trip")
    assert trip.cause == "rom_hard" and abs(float(trip.values["y_rad"])) > 0.2


def test_stale_frames_trip_after_the_documented_count() -> None:
    eng = engine()
    running(eng)
    for _ in range(20):
        eng.step(eng.pipeline.dt)
    real_read = eng.sensors.read
    eng.sensors.read = lambda frame: False  # type: ignore[method-assign]  # the board stops sending
    n = eng.pipeline.config.safety.stale_frame_cycles
    states = [eng.step(eng.pipeline.dt)[SL["engine_state"]][0] for _ in range(n)]
    assert states[:-1] == [EngineState.RUNNING.value] * (n - 1)
    assert states[-1] == EngineState.ESTOP.value  # n cycles = 12 ms at 250 Hz
    eng.sensors.read = real_read  # type: ignore[method-assign]


@pytest.mark.parametrize("stage", ["sensors", "forward_kinematics", "wki", "vme", "reference", "controller"])
def test_nan_at_any_stage_reaches_the_safe_state_in_that_cycle(stage: str) -> None:
    eng = engine()
    pl = eng.pipeline
    running(eng)
    for _ in range(30):
        eng.step(pl.dt)
    nan = np.full(2, np.nan)
    if stage == "sensors":
        real = eng.sensors.read

        def read(frame: Any) -> bool:
            ok = real(frame)
            frame.encoders_rad[3] = np.nan
            return ok

        eng.sensors.read = read  # type: ignore[method-assign]
    elif stage == "forward_kinematics":
        pl.fk.measure = lambda q: (np.full(4, np.nan), np.zeros(3))  # type: ignore[method-assign]
    elif stage == "wki":
        pl.wki.rho_from = lambda xi: nan.copy()  # type: ignore[method-assign]
    elif stage == "vme":
        pl.vme.step = lambda mu: nan.copy()  # type: ignore[method-assign]
    elif stage == "reference":
        pl.planner.step = lambda y: pl.planner.r.__setitem__(0, np.nan)  # type: ignore[method-assign]
    else:
        assert pl.controller is not None
        pl.controller.step = lambda *a, **k: nan.copy()  # type: ignore[method-assign]
    row = eng.step(pl.dt)
    assert row[SL["engine_state"]][0] == EngineState.ESTOP.value
    assert np.all(row[SL["u_out_nm"]] == 0.0) and row[SL["torque_enabled"]][0] == 0.0
    trip = [e for e in pl.events if e.kind == "trip"][-1]
    assert (trip.cause, trip.values["stage"]) == ("nonfinite", stage)


def test_estop_latches_and_needs_an_explicit_clear() -> None:
    eng = engine()
    pl = eng.pipeline
    running(eng)
    for _ in range(300):
        eng.step(pl.dt)
    assert np.max(np.abs(pl.u_out)) > 0.0
    pl.trip("estop", {"reason": "test"})
    row = eng.step(pl.dt)
    assert row[SL["torque_enabled"]][0] == 0.0 and np.all(row[SL["u_out_nm"]] == 0.0)
    with pytest.raises(IllegalTransition, match="allowed now: estop, clear_estop"):
        pl.command("arm")
    pl.command("clear_estop")
    pl.command("arm")
    pl.command("start")
    ramp = [eng.step(pl.dt)[SL["ramp"]][0] for _ in range(5)]
    assert ramp[0] < 0.01 and all(b > a for a, b in itertools.pairwise(ramp))  # output ramps in again


def test_gating_pauses_the_controller_when_the_wki_stalls() -> None:
    eng = engine()
    pl = eng.pipeline
    pl.update_parameters({"pipeline.wki_divisor": 1})  # a filter step every cycle: exact counts below
    running(eng)
    for _ in range(300):
        eng.step(pl.dt)
    real = pl.wki.step

    def rejected(xi: Any, d: Any) -> Any:
        return pl.wki.estimate(ok=False, status="rejected")

    pl.wki.step = rejected  # type: ignore[method-assign]
    rows = [eng.step(pl.dt).copy() for _ in range(6)]
    paused = [r[SL["controller_paused"]][0] for r in rows]
    n = pl.config.upstream_stale_cycles
    assert paused[:n] == [0.0] * n and paused[n] == 1.0
    assert np.all(rows[-1][SL["u_out_nm"]] == 0.0) and rows[-1][SL["engine_state"]][0] == EngineState.RUNNING.value
    pl.wki.step = real  # type: ignore[method-assign]
    rows = [eng.step(pl.dt).copy() for _ in range(3)]
    assert rows[-1][SL["controller_paused"]][0] == 0.0
    assert [e.cause for e in pl.events if e.kind == "controller"][-2:] == ["paused", "resumed"]


def test_parameter_updates_apply_atomically_and_unsafe_ones_are_refused() -> None:
    eng = engine(active=True)
    pl = eng.pipeline
    running(eng)
    assert pl.controller is not None
    p_before = pl.controller.p_hat.copy()
    pl.update_parameters({"controller.k_chi": [0.3, 0.3], "safety.torque_max_nm": 1.5})
    assert pl.controller.config.k_chi == (0.3, 0.3) and pl.supervisor.limits.torque_max_nm == 1.5
    np.testing.assert_array_equal(pl.controller.p_hat, p_before)  # adaptive state kept
    refused = [
        ({"safety.torque_max_nm": 1.8}, "cannot relax torque_max_nm while torque is enabled"),
        ({"controller.kind": "pd"}, "cannot change controller.kind while torque is enabled"),
        ({"wki.flc_order": 3}, "cannot change wki.flc_order while torque is enabled"),
        ({"vme.kind": "iir"}, "cannot change vme.kind while torque is enabled"),
        ({"controller.k_chi": [0.3, -1.0]}, r"controller\.k_chi\[1\]: must be > 0"),
        ({"controller.k_chii": [0.3]}, "controller.k_chii: unknown parameter"),
        ({"safety.torque_max_nm": 3.0}, "safety.torque_max_nm"),
    ]
    for change, msg in refused:
        with pytest.raises(ConfigError, match=msg):
            pl.update_parameters({"controller.k_eps": [5.0, 5.0], **change})  # a valid change in the same batch
        assert pl.controller.config.k_eps == (4.0, 4.0)  # nothing of a refused batch applied
    assert sum(e.kind == "parameters" for e in pl.events) == 1
    pl.command("stop")
    pl.update_parameters({"safety.torque_max_nm": 2.0, "wki.flc_order": 1})  # fine when disarmed
    assert pl.wki.config.flc_order == 1


def test_arming_needs_a_controller_and_healthy_checks() -> None:
    off = engine(kind="off")
    off.step(off.pipeline.dt)
    with pytest.raises(IllegalTransition, match="nothing to arm"):
        off.pipeline.command("arm")
    eng = engine()
    eng.step(eng.pipeline.dt)
    eng.step(eng.pipeline.dt, heartbeat_age_s=1.0)  # idle: a fault, not a latch
    assert eng.pipeline.state is EngineState.IDLE and eng.pipeline.fault == "heartbeat"
    with pytest.raises(IllegalTransition, match="heartbeat"):
        eng.pipeline.command("arm")
    eng.step(eng.pipeline.dt)
    eng.pipeline.command("arm")


def _tracking_engine(kinematics: str) -> Engine:
    sc = scenario(reference="intended", exo_on_s=0.0)
    sc["tremor"] = []
    sc["subject"] = {"user_pid": {"kp": [0.0, 0.0], "ki": [0.0, 0.0], "kd": [0.0, 0.0]}}
    sc["estimation"] = {"kinematics": kinematics}
    return build_engine(build_simulation(parse_scenario(sc)))


@pytest.mark.cross_cpu
def test_known_kinematics_freezes_the_wki_and_the_prescribed_reference_is_tracked() -> None:
    eng = _tracking_engine("known")
    x0 = eng.pipeline.wki.x.copy()
    res = run_headless(eng, 1500, schedule={1: [("command", "arm")], 2: [("command", "start")]})
    ch = res.channels()
    np.testing.assert_array_equal(eng.pipeline.wki.x, x0)  # the EKF never updated
    assert np.all(ch["wki_ok"][1:] == 1.0)
    # r_y is the scenario's intended trajectory itself, not the planner's output
    np.testing.assert_allclose(ch["r_rad"][1:], ch["sim_rho_intended_rad"][1:], atol=1e-9)
    seg = ch["t_s"] >= 1.0
    err = ch["sim_rho_true_rad"][seg] - ch["sim_rho_intended_rad"][seg]
    assert np.sqrt(np.mean(err**2, axis=0)).max() < np.radians(1.0)  # the exoskeleton alone carries the hand
    assert ch["p_hat_hand_mass_kg"][-1] > 0.05  # gravity load learnt from p̂ = 0
    assert not [e for e in res.events if e["kind"] == "trip"]


def test_identified_kinematics_update_the_wki() -> None:
    eng = _tracking_engine("identified")
    x0 = eng.pipeline.wki.x.copy()
    run_headless(eng, 100)
    assert not np.array_equal(eng.pipeline.wki.x, x0)


def _position_engine(**controller: Any) -> Engine:
    sc = scenario(kind="servo_position", **controller)
    sc["servos"] = {"current_limit_a": [0.2, 0.15]}
    return build_engine(build_simulation(parse_scenario(sc)))


def test_servo_position_mode_follows_the_joints_when_armed_and_tracks_the_vme_when_started() -> None:
    eng = _position_engine(exo_on_s=2.0)
    res = run_headless(eng, 1500, schedule={5: [("command", "arm")], 500: [("command", "start")]})
    ch = res.channels()
    armed = (ch["engine_state"] == EngineState.ARMED.value) & (np.arange(1500) > 10)
    running = ch["t_s"] > 3.5  # past the 1 s ramp-in
    q = ch["encoders_rad"][:, 0:2]
    # armed: the goal is the present angle (the servos act as dampers only: their velocity gain,
    # and the stiffness on a one-cycle-old angle), so there is no pull toward any position
    np.testing.assert_allclose(ch["servo_goal_rad"][armed], q[armed], atol=1e-12)
    # running: the goal is the planner's reference, which follows the VME of the servo angles
    np.testing.assert_allclose(ch["servo_goal_rad"][running], ch["r_rad"][running], atol=1e-12)
    assert np.sqrt(np.mean((ch["r_rad"][running] - q[running]) ** 2)) < np.radians(1.0)
    # the current limits hold (the servos' own loop clips at 0.2 and 0.15 A)
    cur = np.abs(ch["servo_current_a"][running])
    assert np.nanmax(cur[:, 0]) <= 0.2 + 1e-9 and np.nanmax(cur[:, 1]) <= 0.15 + 1e-9
    assert np.all(np.isnan(ch["servo_goal_rad"][ch["engine_state"] == EngineState.IDLE.value]))
    assert not [e for e in res.events if e["kind"] == "trip"]


@pytest.mark.cross_cpu
def test_passive_position_example_suppresses_tremor_against_exo_off() -> None:
    from tawe_lab.scenario import load_scenario
    from tawe_lab.sim import run_simulation

    s = run_simulation(load_scenario(ROOT / "examples" / "passive_position.toml", duration_s=15.0)).summary
    red = s["tremor_power_reduction"]
    assert red["wfe"] > 0.4 and red["rud"] > 0.3  # measured 0.58 / 0.45 over 40 s
    assert s["voluntary_tracking_rms_rad"]["wfe"] <= s["baseline_voluntary_tracking_rms_rad"]["wfe"]
    assert s["max_abs_servo_current_a"][0] <= 0.2 and s["max_abs_servo_current_a"][1] <= 0.15


def test_a_sink_refuses_the_other_kind_of_command() -> None:
    eng = _position_engine(exo_on_s=0.5)
    eng.start()
    eng.servos.activate()
    with pytest.raises(DeviceFault, match="position mode"):
        eng.servos.write(np.zeros(2))
    eng.servos.deactivate()


def test_a_failing_sensor_source_trips_with_one_event_not_one_per_cycle() -> None:
    eng = engine()
    real = eng.sensors.read
    calls = {"n": 0}

    def flaky(frame: Any) -> bool:
        calls["n"] += 1
        if 20 <= calls["n"] < 60:
            raise DeviceFault("sensor board: the port closed (cable unplugged?)")
        return real(frame)

    eng.sensors.read = flaky  # type: ignore[method-assign]
    running(eng)
    res = run_headless(eng, 100)
    reads = [e for e in res.events if e["kind"] == "device" and e["cause"] == "read_error"]
    trips = [e for e in res.events if e["kind"] == "trip"]
    assert len(reads) == 1 and "cable" in reads[0]["values"]["error"]
    assert trips and trips[0]["cause"] == "corrupt_frame"  # invalid frames in a row → safe state


@given(
    st.lists(
        st.lists(st.one_of(st.floats(-1e300, 1e300), st.sampled_from([np.nan, np.inf, -np.inf])), min_size=1, max_size=8),
        min_size=1,
        max_size=4,
    )
)
def test_the_stage_check_finds_every_nan_and_inf(vectors: list[list[float]]) -> None:
    from tawe_engine.pipeline import _finite

    arrays = [np.array(v) for v in vectors]
    # every element within ±1e300 and at most 32 of them: the sum cannot overflow to ±Inf
    assert _finite(*arrays) == all(bool(np.all(np.isfinite(a))) for a in arrays)
    assert _finite(np.zeros((2, 2)), np.array([1.0, np.nan])) is False


def test_the_observer_is_fed_the_measured_y_and_the_torque_applied_the_cycle_before() -> None:
    """rho_dot_estimator = "observer": each cycle the observer gets that cycle's measured y and
    J_uᵀ u_out of the cycle before (the torque applied since), and its v̂ is the ẏ the controller
    and the telemetry get; the controller acts on it."""
    eng = engine(False, rho_dot_estimator="observer", rho_observer_bandwidth_hz=20.0)
    pipe = eng.pipeline
    obs = pipe.observer
    assert obs is not None
    calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    step = obs.step

    def spy(y: np.ndarray, u_y: np.ndarray) -> None:
        calls.append((y.copy(), u_y.copy(), pipe._J_u.copy()))
        step(y, u_y)

    obs.step = spy  # type: ignore[method-assign]
    res = run_headless(eng, 700, schedule={1: [("command", "arm")], 100: [("command", "start")]})
    ch = res.channels()
    assert len(calls) == ch["t_s"].size  # one step per cycle (every frame is new and valid here)
    for k, (y, u_y, J_u) in enumerate(calls):
        np.testing.assert_array_equal(y, ch["rho_rad"][k])
        expected = J_u.T @ ch["u_out_nm"][k - 1] if k else np.zeros(2)
        np.testing.assert_allclose(u_y, expected, rtol=0, atol=1e-12)
    replay = RhoObserver(obs.config)
    for k, (y, u_y, _) in enumerate(calls):
        replay.step(y, u_y)
        np.testing.assert_allclose(replay.v_hat, ch["rho_dot_rad_s"][k], rtol=0, atol=1e-12)
    assert np.max(np.abs(ch["u_out_nm"])) > 0.05 and not any(e["kind"] == "trip" for e in res.events)
