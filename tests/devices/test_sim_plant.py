"""The simulated plant as a device: lifecycle, writes refused unless active, sensor model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.dxl.control_table import CURRENT_UNIT_A
from devices.sim_plant import ENCODER_LSB_RAD, XM430_TORQUE_CONSTANT_NM_A
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, SensorFrame
from tawe_engine.runtime.engine import run_headless
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_engine, build_simulation, schedule_for


def test_lifecycle_and_refused_writes() -> None:
    eng = build_engine(build_simulation(parse_scenario({"controller": {"kind": "iorac"}})))
    servos, sensors = eng.servos, eng.sensors
    frame = SensorFrame()
    assert servos.state is DeviceState.UNCONFIGURED and not sensors.read(frame)
    with pytest.raises(DeviceFault, match="refused while unconfigured"):
        servos.write(np.ones(2))
    with pytest.raises(DeviceFault, match="cannot go from unconfigured to active"):
        servos.activate()
    eng.start()
    assert servos.state is DeviceState.INACTIVE and sensors.read(frame) and frame.valid
    with pytest.raises(DeviceFault, match="refused while inactive"):
        servos.write(np.ones(2))
    servos.activate()
    servos.write(np.array([0.5, -0.2]))
    np.testing.assert_allclose(servos.torque, [0.5, -0.2])
    servos.deactivate()
    assert np.all(servos.torque == 0.0)  # torque off means zero torque on the plant
    eng.shutdown()
    assert servos.state is DeviceState.UNCONFIGURED and sensors.state is DeviceState.UNCONFIGURED


@pytest.mark.cross_cpu
def test_encoders_are_quantized_and_the_imu_measures_gravity() -> None:
    sc = parse_scenario({"noise": {"encoder": True, "imu": True}})
    eng = build_engine(build_simulation(sc))
    eng.start()
    frame = SensorFrame()
    seqs, errs = [], []
    for _ in range(50):
        eng.sensors.read(frame)
        seqs.append(frame.seq)
        errs.append(frame.encoders_rad - eng.plant.plant.q[2:8])  # type: ignore[union-attr]
        k = frame.encoders_rad / ENCODER_LSB_RAD
        np.testing.assert_allclose(k, np.round(k), atol=1e-9)
        eng.plant.advance()  # type: ignore[union-attr]
    e = np.array(errs) / ENCODER_LSB_RAD
    assert np.max(np.abs(e)) < 6 and 0.5 < np.std(e) < 1.5  # σ = 1 LSB noise, then 12-bit quantization
    assert seqs == list(range(50))
    assert abs(np.linalg.norm(frame.accel_m_s2) - 9.81) < 0.5  # the forearm is at rest: |f| ≈ g


def test_the_current_reading_is_the_torque_the_servos_apply() -> None:
    """Current mode: a command beyond the servo's Current Limit is applied (and read) at the
    limit, in the XM430's 2.69 mA units; torque off reads NaN (no reading)."""
    sc = parse_scenario({"servos": {"current_limit_a": [0.5, 0.8]}, "noise": {"current": False}})
    eng = build_engine(build_simulation(sc))
    eng.start()
    dev, frame = eng.plant, SensorFrame()
    assert dev is not None
    eng.sensors.read(frame)
    assert np.all(np.isnan(frame.servo_current_a))
    eng.servos.activate()
    eng.servos.write(np.array([5.0, -0.1]))
    dev.advance()
    eng.sensors.read(frame)
    kt = XM430_TORQUE_CONSTANT_NM_A
    np.testing.assert_allclose(dev.applied, [0.5 * kt, -0.1])  # saturated at 0.5 A, the other as commanded
    np.testing.assert_allclose(frame.servo_current_a, [0.5, -0.1 / kt], atol=CURRENT_UNIT_A / 2 + 1e-12)
    assert np.allclose(frame.servo_current_a / CURRENT_UNIT_A, np.round(frame.servo_current_a / CURRENT_UNIT_A))
    eng.shutdown()


def _prescribed_run(*, held: bool) -> dict[str, object]:
    """IO-RAC pushing the wrist along a prescribed trajectory (sec. 4.4.2), with the wrist free or
    held (a jammed joint); the supervisor's current limit at 0.5 A (0.9 N·m)."""
    sc = parse_scenario(
        {
            "run": {"duration_s": 8.0, "seed": 1},
            "controller": {"kind": "iorac", "exo_on_s": 1.0, "reference": "intended"},
            "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
            "safety": {"current_max_a": 0.5},
        }
    )
    sim = build_simulation(sc)
    eng = build_engine(sim)
    assert eng.plant is not None
    if held:
        eng.plant.hold_wrist(sim.plant.q[:2].copy())
    r = run_headless(eng, 8 * 250, schedule=schedule_for(sc))
    cur = r.channels()["servo_current_a"]
    return {"trips": [e for e in r.events if e["kind"] == "trip"], "max_current_a": float(np.nanmax(np.abs(cur)))}


def test_a_blocked_joint_trips_the_current_limit_in_simulation() -> None:
    free = _prescribed_run(held=False)
    assert free["trips"] == [] and free["max_current_a"] < 0.3  # measured 0.17 A
    held = _prescribed_run(held=True)
    trips = held["trips"]
    assert isinstance(trips, list) and trips and trips[0]["cause"] == "current_limit"
    assert abs(float(trips[0]["values"]["current_a"])) > 0.5


_SIMS: dict[str, object] = {}


def _sim(mode: str) -> object:
    """One simulation per servo mode, shared by the examples (building the plant is the slow part)."""
    if mode not in _SIMS:
        kind = "servo_position" if mode == "position" else "iorac"
        _SIMS[mode] = build_simulation(parse_scenario({"controller": {"kind": kind}}))
    return _SIMS[mode]


@pytest.mark.cross_cpu
@settings(max_examples=60, deadline=None)
@given(
    mode=st.sampled_from(["current", "position"]),
    torque_max=st.floats(0.05, 2.0),
    limits=st.tuples(st.floats(0.01, 3.2), st.floats(0.01, 3.2)),
    command=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)) | st.tuples(st.just(math.nan), st.floats(-1.0, 1.0)),
)
def test_the_servos_never_apply_more_than_the_torque_ceiling(
    mode: str, torque_max: float, limits: tuple[float, float], command: tuple[float, float]
) -> None:
    """For any valid torque_max_nm and servo Current Limit, and any command (NaN included), the
    torque the simulated servos apply stays within min(torque_max_nm, 2 N·m), in current and in
    servo-position mode (there the command is a goal angle, and the servos' loop makes the force)."""
    from devices.sim_plant import SimulatedTawe
    from tawe_engine.safety import HARD_TORQUE_CEILING_NM, effective_current_limit_a

    sim = _sim(mode)
    eff = effective_current_limit_a(limits, torque_max, (XM430_TORQUE_CONSTANT_NM_A,) * 2)
    dev = SimulatedTawe(
        sim.plant, sim.excitation, plant_steps_per_cycle=4, rng=np.random.default_rng(0),  # type: ignore[attr-defined]
        servo_mode=mode, current_limit_a=eff,  # type: ignore[arg-type]
    )  # fmt: skip
    dev.servos.configure()
    dev.servos.activate()
    u = np.asarray(command, dtype=float)
    write = dev.servos.write if mode == "current" else dev.servos.write_position
    if not np.all(np.isfinite(u)):
        with pytest.raises(DeviceFault, match="non-finite"):
            write(u)
        return
    write(u if mode == "current" else np.clip(u, -3.0, 3.0))
    dev.advance()
    ceiling = min(torque_max, HARD_TORQUE_CEILING_NM)
    assert np.all(np.abs(dev.applied) <= ceiling * (1 + 1e-12)), (dev.applied, ceiling)
    dev.servos.deactivate()
