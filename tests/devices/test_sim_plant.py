"""The simulated plant as a device: lifecycle, writes refused unless active, sensor model."""

from __future__ import annotations

import numpy as np
import pytest

from devices.sim_plant import ENCODER_LSB_RAD
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, SensorFrame
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_engine, build_simulation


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
