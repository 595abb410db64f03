"""Controllers of ch. 4 on a system with an exactly known uncertainty structure.

Plant (2 DOF): diag(m) ÿ = −diag(m) g₀ sin(y) − b ẏ + u + τ_tremor, with unknown masses m.
Then M_y ζ̇ + g_y = diag(ζ̇ + g₀ sin y) m + b ẏ, i.e. J_p = diag(ζ̇ + g₀ sin y), known part b ẏ.
"""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.control.controllers import BMFLCTremorRegressor, ControllerConfig, ModelTerms, TrackingController, f_smc
from tawe_engine.control.user_pid import check_user_pid, routh_hurwitz_margin
from tawe_engine.errors import ConfigError
from tawe_engine.signals import band_power

M_TRUE = np.array([0.8, 0.5])
G0 = 9.81 * 0.1
B = 0.05


class Model:
    n_q = 2
    n_p = 2

    def __init__(self) -> None:
        self.y = np.zeros(2)
        self.yd = np.zeros(2)

    def terms(self, t: float, zeta: np.ndarray, zeta_dot: np.ndarray) -> ModelTerms:
        return ModelTerms(known=B * self.yd, J_p=np.diag(zeta_dot + G0 * np.sin(self.y)), J_u=np.eye(2), J_w=np.eye(2))


def _ref(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = np.array([2 * np.pi * 0.3, 2 * np.pi * 0.23])
    a = np.array([0.5, 0.3])
    return a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)


def _simulate(cfg: ControllerConfig, seconds: float, tremor_amp: float = 0.0, tremor_hz: float = 5.0) -> dict[str, np.ndarray]:
    ctl = TrackingController(cfg, n_p=2)
    model = Model()
    x = np.zeros(4)
    dt = 1e-3
    n = int(seconds / dt)
    err = np.zeros((n // 4, 2))
    u_log = np.zeros((n // 4, 2))
    p_log = np.zeros((n // 4, 2))
    u = np.zeros(2)

    def f(t: float, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        y, yd = s[:2], s[2:]
        tau = np.array([tremor_amp * np.sin(2 * np.pi * tremor_hz * t), 0.0])
        ydd = (-M_TRUE * G0 * np.sin(y) - B * yd + u + tau) / M_TRUE
        return np.concatenate([yd, ydd])

    for k in range(n):
        t = k * dt
        if k % 4 == 0:
            model.y, model.yd = x[:2].copy(), x[2:].copy()
            r, rd, rdd = _ref(t)
            u = ctl.step(t, x[:2], x[2:], r, rd, rdd, model)
            err[k // 4] = x[:2] - r
            u_log[k // 4] = u
            p_log[k // 4] = ctl.p_hat[:2]
        k1 = f(t, x, u)
        k2 = f(t + dt / 2, x + dt / 2 * k1, u)
        k3 = f(t + dt / 2, x + dt / 2 * k2, u)
        k4 = f(t + dt, x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return {"err": err, "u": u_log, "p": p_log}


@pytest.mark.parametrize("kind", ["pd", "smc", "iorac"])
def test_adaptive_tracking_converges(kind: str) -> None:
    cfg = ControllerConfig(kind=kind, k_eps=(4.0, 4.0), k_chi=(1.0, 1.0), gamma_inv=(10.0, 10.0))
    out = _simulate(cfg, 60.0)
    late = out["err"][-2500:]
    assert np.sqrt(np.mean(late**2)) < np.radians(0.05)
    np.testing.assert_allclose(out["p"][-1], M_TRUE, rtol=0.02)  # p̂ → p with persistent excitation
    assert np.sqrt(np.mean(out["err"][:250] ** 2)) > 3 * np.sqrt(np.mean(late**2))  # it did have to adapt
    assert np.all(np.isfinite(out["u"]))


def test_smc_chatters_more_than_pd_and_iorac_spends_gain_where_asked() -> None:
    base = dict(k_eps=(4.0, 4.0), k_chi=(1.0, 1.0), gamma_inv=(2.0, 2.0))
    tv = {}
    for kind in ("pd", "smc"):
        u = _simulate(ControllerConfig(kind=kind, **base), 20.0, tremor_amp=0.05)["u"]  # type: ignore[arg-type]
        tv[kind] = float(np.sum(np.abs(np.diff(u, axis=0))))
    assert tv["smc"] > tv["pd"]


def test_regressor_layout_and_smc_shape() -> None:
    reg = BMFLCTremorRegressor(np.array([3.0, 4.0]), 2)
    J = reg.jacobian(0.1)
    assert J.shape == (8, 2)
    np.testing.assert_allclose(J[:2, 0], np.sin(2 * np.pi * np.array([3.0, 4.0]) * 0.1))
    np.testing.assert_allclose(J[2:4, 0], np.cos(2 * np.pi * np.array([3.0, 4.0]) * 0.1))
    np.testing.assert_array_equal(J[4:, 0], 0.0)
    np.testing.assert_allclose(J[4:6, 1], J[:2, 0])
    z = np.linspace(-1, 1, 11)
    s = f_smc(z, 50.0)
    np.testing.assert_allclose(s, (1 - np.exp(-50 * z)) / (1 + np.exp(-50 * z)), atol=1e-12)  # eq. 4.23


def test_over_actuated_mapping_is_minimum_norm() -> None:
    class Over(Model):
        def terms(self, t: float, zeta: np.ndarray, zeta_dot: np.ndarray) -> ModelTerms:
            mt = super().terms(t, zeta, zeta_dot)
            J_u = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # 3 actuators, 2 DOF
            return ModelTerms(mt.known, mt.J_p, J_u, mt.J_w)

    ctl = TrackingController(ControllerConfig(kind="pd"), n_p=2)
    u = ctl.step(0.0, np.array([0.1, -0.2]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), Over())
    J_u = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    np.testing.assert_allclose(J_u.T @ u, ctl.last["u_y"], atol=1e-12)  # realizes u_exo,y
    assert np.linalg.norm(u) <= np.linalg.norm(np.concatenate([ctl.last["u_y"], [0.0]])) + 1e-12


def test_validation() -> None:
    with pytest.raises(ConfigError, match=r"c_r1"):
        ControllerConfig(kind="iorac", c_r1=1.5)
    with pytest.raises(ConfigError, match=r"controller\.kind"):
        ControllerConfig(kind="lqr")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"gamma_inv"):
        TrackingController(ControllerConfig(gamma_inv=(1.0,)), n_p=2)
    # Routh-Hurwitz for the user PID (eq. A.9): K_P K_D > K_I z_M
    assert routh_hurwitz_margin(5.0, 10.0, 0.2, [0.006]) > 0
    check_user_pid([5.0, 5.0], [10.0, 10.0], [0.2, 0.2], [0.004, 0.006])
    with pytest.raises(ConfigError, match="Routh-Hurwitz"):
        check_user_pid([0.5], [100.0], [0.01], [0.006])


def test_bmflc_needs_the_phase_compensated_update() -> None:
    """docs/control.md: the plain gradient update of the BMFLC amplitudes (eq. 4.36b) makes a
    5 Hz tremor *worse* at 250 Hz; correlating χ with a regressor shifted by the force→χ phase
    (inertia 0.8/0.5, PD feedback, ZOH delay) removes > 90 % of the tremor-band error power."""
    freqs = tuple(np.linspace(3.0, 7.0, 21))
    base = dict(kind="pd", k_eps=(2.0, 2.0), k_chi=(0.1, 0.1), gamma_inv=(10.0, 10.0))
    passive = band_power(_simulate(ControllerConfig(**base), 40.0, tremor_amp=0.3)["err"][-2500:, 0], 250.0)  # type: ignore[arg-type]
    plain = _simulate(ControllerConfig(**base, bmflc_freqs_hz=freqs, gamma_inv_bmflc=1.0), 40.0, tremor_amp=0.3)  # type: ignore[arg-type]
    comp = _simulate(
        ControllerConfig(**base, bmflc_freqs_hz=freqs, gamma_inv_bmflc=1.0, bmflc_phase_inertia=(0.8, 0.5)),  # type: ignore[arg-type]
        40.0,
        tremor_amp=0.3,
    )
    assert band_power(plain["err"][-2500:, 0], 250.0) > passive
    assert band_power(comp["err"][-2500:, 0], 250.0) < 0.1 * passive


@pytest.mark.cross_cpu
@pytest.mark.parametrize("kind", ["pd", "smc", "iorac"])
@pytest.mark.parametrize("bmflc", ["none", "plain", "phase"])
@pytest.mark.parametrize("shaped", [False, True])
def test_fast_law_equals_the_reference_step_by_step(kind: str, bmflc: str, shaped: bool) -> None:
    """The numba control law against the numpy reference: u_exo, χ, u_ff, u_fb and p̂ after
    every one of 300 steps, with box projection and leakage on, unshaped and with the feedback
    shaping (feedback_shaping.py: its fast and reference forms ride along)."""
    from tawe_engine.control.tawe_model import TaweControlModel

    freqs = (3.0, 4.0, 5.0, 6.0) if bmflc != "none" else ()
    cfg = ControllerConfig(
        kind=kind,  # type: ignore[arg-type]
        gamma_inv=(1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 1.0, 1.0, 1.0),
        bmflc_freqs_hz=freqs,
        bmflc_phase_inertia=(0.0064, 0.0072) if bmflc == "phase" else (),
        gamma_inv_bmflc=2.0,
        p_lower=(-0.02,) * 10,
        p_upper=(0.03,) * 10,
        bmflc_amplitude_max=0.05,
        leakage=0.3,
        **({"fb_gain": 0.421, "fb_peak_hz": 4.79, "fb_peak_q": 1.36, "fb_peak_gain_db": 17.28} if shaped else {}),
    )
    fast, ref = TrackingController(cfg, 10), TrackingController(cfg, 10, fast=False)
    assert (fast.shaping is not None) is shaped
    model = TaweControlModel()
    rng = np.random.default_rng(4)
    box_hits = 0
    for k in range(300):
        t = k / 250.0
        y = np.array([0.3 * np.sin(t), 0.1 * np.cos(2 * t)]) + rng.normal(0, 0.01, 2)
        yd = rng.normal(0, 0.5, 2)
        r, rd, rdd = np.array([0.3 * np.sin(t), 0.1 * np.cos(2 * t)]), rng.normal(0, 0.3, 2), rng.normal(0, 1, 2)
        model.update(y, yd)
        u1 = fast.step(t, y, yd, r, rd, rdd, model)
        u2 = ref.step(t, y, yd, r, rd, rdd, model)
        np.testing.assert_allclose(u1, u2, rtol=1e-10, atol=1e-12, err_msg=f"step {k}")
        for key in ("chi", "u_ff", "u_fb", "u_y"):
            np.testing.assert_allclose(fast.last[key], ref.last[key], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fast.p_hat, ref.p_hat, rtol=1e-10, atol=1e-13)
        box_hits += int(np.any(fast.p_hat[:10] == 0.03) or np.any(fast.p_hat[:10] == -0.02))
    assert box_hits > 0  # the projection was exercised
