"""Reference planner r_y = f(t, y_vol) (eq. 5.3): poles, zero lag, range of motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tawe_engine.control.reference import ReferenceConfig, ReferencePlanner
from tawe_engine.errors import ConfigError


def test_the_loop_has_a_triple_pole_at_theta() -> None:
    cfg = ReferenceConfig(cutoff_hz=2.0)
    a, b, g = cfg.gains()
    dt = 1.0 / cfg.rate_hz
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    K = np.array([a, b / dt, 2 * g / dt**2])
    M = (np.eye(3) - np.outer(K, [1.0, 0.0, 0.0])) @ A
    theta = math.exp(-2 * math.pi * 2.0 * dt)
    np.testing.assert_allclose(np.poly(M), np.poly([theta] * 3), atol=1e-12)


def test_quadratic_targets_are_tracked_without_lag() -> None:
    p = ReferencePlanner(ReferenceConfig(cutoff_hz=2.0))
    dt = p.dt
    y = lambda t: 0.1 + 0.05 * t - 0.02 * t * t  # noqa: E731  (stays well inside the ROM)
    p.reset(np.array([y(0.0), 0.0]))
    for k in range(1, 1000):
        p.step(np.array([y(k * dt), 0.0]))
    t = 999 * dt
    assert abs(p.r[0] - y(t)) < 1e-9
    assert abs(p.r_dot[0] - (0.05 - 0.04 * t)) < 1e-7 and abs(p.r_ddot[0] + 0.04) < 1e-5


def test_reference_stays_inside_the_range_of_motion_and_is_smooth() -> None:
    cfg = ReferenceConfig()
    p = ReferencePlanner(cfg)
    p.reset(np.zeros(2))
    rs, jerk = [], []
    prev_rdd = p.r_ddot.copy()
    for k in range(3000):
        t = k * p.dt
        p.step(np.array([2.0 * math.sin(2 * math.pi * 0.3 * t), -1.5]))  # far beyond both limits
        rs.append(p.r.copy())
        jerk.append(np.abs(p.r_ddot - prev_rdd) / p.dt)
        prev_rdd = p.r_ddot.copy()
    r = np.array(rs)
    assert np.all(r[:, 0] <= cfg.upper_rad[0] + 1e-12) and np.all(r[:, 0] >= cfg.lower_rad[0] - 1e-12)
    assert np.all(r[:, 1] >= cfg.lower_rad[1] - 1e-12)
    assert np.max(r[:, 0]) > cfg.upper_rad[0] - 2 * cfg.margin_rad  # it does use the range
    assert np.max(np.array(jerk)[500:]) < 200.0  # bounded jerk once the initial transient is over


def test_validation() -> None:
    with pytest.raises(ConfigError, match="cutoff_hz"):
        ReferenceConfig(cutoff_hz=100.0)
    with pytest.raises(ConfigError, match="four margins"):
        ReferenceConfig(lower_rad=(-0.1, -0.5), upper_rad=(0.1, 0.5))


def test_prescribed_trajectory_has_its_analytic_derivatives() -> None:
    from tawe_engine.control.reference import PrescribedTrajectory, TrajectoryConfig

    cfg = TrajectoryConfig(
        freq_hz=((0.2, 0.35), (0.3, 0.0)), a=((0.2, 0.1), (0.1, 0.0)), b=((0.05, -0.1), (0.0, 0.05)), offset=(0.1, -0.05)
    )
    tr = PrescribedTrajectory(cfg)
    h = 1e-4
    for t in (0.0, 1.3, 7.77):
        tr.at(t - h)
        rm = tr.r.copy()
        tr.at(t + h)
        rp = tr.r.copy()
        tr.at(t)
        w = 2 * np.pi * np.asarray(cfg.freq_hz)
        expect = np.asarray(cfg.offset) + np.sum(np.asarray(cfg.a) * np.sin(w * t) + np.asarray(cfg.b) * np.cos(w * t), axis=1)
        np.testing.assert_allclose(tr.r, expect, atol=1e-12)
        np.testing.assert_allclose(tr.r_dot, (rp - rm) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(tr.r_ddot, (rp - 2 * tr.r + rm) / h**2, atol=2e-4)


def test_a_trajectory_that_can_leave_the_range_of_motion_is_refused() -> None:
    from tawe_engine.control.reference import PrescribedTrajectory, TrajectoryConfig

    cfg = TrajectoryConfig(freq_hz=((0.2,), (0.3,)), a=((0.3,), (0.3,)), b=((0.0,), (0.35,)), offset=(0.0, 0.0))
    with pytest.raises(ConfigError, match="outside the range"):
        PrescribedTrajectory(cfg)  # RUD peak 0.46 rad > 25°
    with pytest.raises(ConfigError, match=r"\(n, K\)"):
        TrajectoryConfig(freq_hz=((0.2,),), a=((0.3, 0.1),), b=((0.0,),), offset=(0.0,))
