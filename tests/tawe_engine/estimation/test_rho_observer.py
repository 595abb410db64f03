"""The extended-state observer of the wrist angles (tawe_engine.estimation.rho_observer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tawe_engine.errors import ConfigError
from tawe_engine.estimation.lowpass import CausalLowPass, LowPassConfig
from tawe_engine.estimation.rho_observer import RhoObserver, RhoObserverConfig, eso_matrices

H = 1.0 / 250.0
LSB = 2 * math.pi / 4096


@pytest.mark.parametrize("bandwidth_hz", [3.0, 15.0, 40.0])
def test_the_error_poles_sit_at_the_bandwidth(bandwidth_hz: float) -> None:
    """(I − L C) A has the characteristic polynomial (z − exp(−ω_o h))³ (compared as polynomial
    coefficients: a triple root itself is ill-conditioned)."""
    A, B, L = eso_matrices(0.0064, H, bandwidth_hz)
    C = np.array([[1.0, 0.0, 0.0]])
    E = (np.eye(3) - np.outer(L, C)) @ A
    z = math.exp(-2 * math.pi * bandwidth_hz * H)
    np.testing.assert_allclose(np.poly(E), np.poly([z, z, z]), atol=1e-10)
    np.testing.assert_allclose(B, [H * H / (2 * 0.0064), H / 0.0064, 0.0])


def _plant(n: int, M: float, d_of_t, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A double integrator M ÿ = u + d under ZOH inputs, integrated finely: y, ẏ at the cycles, u."""
    sub = 20
    y = v = 0.0
    ys, vs = np.zeros(n), np.zeros(n)
    u = 0.02 * rng.standard_normal(n)
    for k in range(n):
        ys[k], vs[k] = y, v
        for j in range(sub):
            t = (k + j / sub) * H
            a = (u[k] + d_of_t(t)) / M
            y += v * H / sub + 0.5 * a * (H / sub) ** 2
            v += a * H / sub
    return ys, vs, u


@pytest.mark.cross_cpu
def test_fast_and_reference_forms_agree_step_by_step() -> None:
    rng = np.random.default_rng(3)
    cfg = RhoObserverConfig(inertia_kgm2=(0.0064, 0.0072), bandwidth_hz=12.0)
    fast, ref = RhoObserver(cfg), RhoObserver(cfg)
    for _ in range(500):
        y = rng.normal(0.0, 0.3, 2)
        u = rng.normal(0.0, 0.5, 2)
        fast.step(y, u)
        ref.step_reference(y, u)
        np.testing.assert_allclose(fast.x, ref.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fast.v_hat, fast.x[:, 1])


def test_known_input_and_a_constant_disturbance_are_followed_exactly() -> None:
    """Noise-free: the model is exact but for d, so a constant d is estimated (d̂ → d) and then
    ŷ, v̂ equal the plant's y, ẏ; the applied torque itself moves v̂ without lag."""
    M = 0.0064
    rng = np.random.default_rng(1)
    y, v, u = _plant(1500, M, lambda t: 0.05, rng)
    obs = RhoObserver(RhoObserverConfig(inertia_kgm2=(M,), bandwidth_hz=10.0))
    for k in range(1500):
        obs.step(y[k : k + 1], u[k - 1 : k] if k else np.zeros(1))
    assert obs.d_hat[0] == pytest.approx(0.05, rel=1e-3)
    assert abs(obs.v_hat[0] - v[-1]) < 1e-4 * np.max(np.abs(v))
    assert abs(obs.y_hat[0] - y[-1]) < 1e-6


def _velocity_errors(y: np.ndarray, v: np.ndarray, u: np.ndarray, bandwidths: tuple[float, ...]) -> dict[str, float]:
    """RMS error of ẏ after the first 2 s: the observer at each bandwidth, and the engine's other
    estimator (the difference over one cycle through a 2nd-order Butterworth at 20 Hz)."""
    n = y.size
    tail = slice(500, None)
    out = {}
    for bw in bandwidths:
        obs = RhoObserver(RhoObserverConfig(inertia_kgm2=(0.0064,), bandwidth_hz=bw))
        est = np.zeros(n)
        for k in range(n):
            obs.step(y[k : k + 1], u[k - 1 : k] if k else np.zeros(1))
            est[k] = obs.v_hat[0]
        out[f"observer_{bw:g}"] = float(np.sqrt(np.mean((est[tail] - v[tail]) ** 2)))
    lp = CausalLowPass(LowPassConfig(fs=250.0, cutoff_hz=20.0, order=2), 1)
    est = np.array([lp.step((y[k] - y[k - 1]) / H if k else 0.0)[0] for k in range(n)])
    out["difference_20"] = float(np.sqrt(np.mean((est[tail] - v[tail]) ** 2)))
    return out


def test_lag_and_noise_against_the_filtered_difference() -> None:
    """The trade the bandwidth sets (docs/control.md), on a double integrator with the inertia of
    the published wrist: the motion the applied torque causes is followed without lag (the
    filtered difference lags it); an unknown 5 Hz tremor torque is followed with less lag than
    the 20 Hz filtered difference from 15 Hz up; the encoder noise passed grows with the
    bandwidth, and at 15 Hz it is more than the filtered difference passes."""
    M = 0.0064
    n = 2500
    y, v, u = _plant(n, M, lambda t: 0.0, np.random.default_rng(7))
    known = _velocity_errors(y, v, u, (10.0,))
    assert known["observer_10"] < 1e-6 < 0.01 < known["difference_20"]
    y, v, u = _plant(n, M, lambda t: 0.1 * math.sin(2 * math.pi * 5.0 * t), np.random.default_rng(7))
    lag = _velocity_errors(y, v, u, (10.0, 15.0, 20.0))
    assert lag["observer_20"] < lag["observer_15"] < 0.7 * lag["difference_20"] < lag["observer_10"]
    y, v, u = _plant(n, M, lambda t: 0.0, np.random.default_rng(7))
    meas = np.round((y + LSB * np.random.default_rng(8).standard_normal(n)) / LSB) * LSB  # 1 LSB noise, quantized
    noise = _velocity_errors(meas, v, u, (10.0, 15.0, 20.0))
    assert noise["observer_10"] < noise["observer_15"] < noise["observer_20"]
    assert noise["observer_15"] > 1.3 * noise["difference_20"]


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"bandwidth_hz": 0.0}, "rho_observer.bandwidth_hz"),
        ({"bandwidth_hz": 70.0}, "rho_observer.bandwidth_hz"),
        ({"bandwidth_hz": math.nan}, "rho_observer.bandwidth_hz"),
        ({"inertia_kgm2": (0.0064, -1.0)}, "rho_observer.inertia_kgm2"),
        ({"inertia_kgm2": ()}, "rho_observer.inertia_kgm2"),
        ({"rate_hz": 0.0}, "rho_observer.rate_hz"),
    ],
)
def test_bad_configurations_are_refused_by_field(kw: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as e:
        RhoObserverConfig(**kw)  # type: ignore[arg-type]
    assert e.value.field == field
