"""IMU tilt fusion: gravity direction from gyro + accelerometer (sec. 6.1.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tawe_engine import geometry as geo
from tawe_engine.estimation.tilt import TiltConfig, TiltEstimator

G = 9.81


@pytest.mark.cross_cpu
def test_static_tilt_is_recovered_and_noise_is_averaged() -> None:
    R = geo.rot_x(0.3) @ geo.rot_y(-0.2)  # IMU orientation in the world
    f_true = R.T @ np.array([0.0, 0.0, G])  # specific force at rest, IMU axes
    est = TiltEstimator()
    rng = np.random.default_rng(0)
    for _ in range(2500):
        est.step(rng.normal(0, 0.01, 3), f_true + rng.normal(0, 0.2, 3))
    g_true = R.T @ np.array([0.0, 0.0, -1.0])
    assert np.degrees(math.acos(float(np.clip(est.g_dir @ g_true, -1, 1)))) < 0.3
    roll, pitch = est.tilt_rad()
    assert np.isfinite(roll) and np.isfinite(pitch)


@pytest.mark.cross_cpu
def test_rotation_is_followed_by_the_gyro_while_the_accelerometer_is_gated() -> None:
    """The IMU rolls at 1 rad/s while the forearm accelerates (|f| far from g): the estimate
    must follow the gyro alone."""
    est = TiltEstimator(TiltConfig(tau_s=1.0))
    dt = est.dt
    est.step(np.zeros(3), np.array([0.0, 0.0, G]))
    w = np.array([1.0, 0.0, 0.0])
    for k in range(250):
        R = geo.rot_x(w[0] * (k + 1) * dt)
        f = R.T @ np.array([0.0, 0.0, 2.0 * G])  # accelerating upward at 1 g: gated
        est.step(w, f)
        assert not est.corrected
    g_true = geo.rot_x(1.0).T @ np.array([0.0, 0.0, -1.0])
    assert np.degrees(math.acos(float(np.clip(est.g_dir @ g_true, -1, 1)))) < 0.5
