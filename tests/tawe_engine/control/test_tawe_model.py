"""TAWE's control model with the hand unknown: known part + J_pᵀ p equals the full reduced model."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.control.tawe_model import TaweControlModel, _true_hand_params, hand_at_frame_origin
from tawe_engine.dynamics.reduced import ControlTargetingModel


@pytest.mark.cross_cpu
def test_hand_regressor_reproduces_the_reduced_model() -> None:
    p = hand_at_frame_origin()  # the hand COM on its frame origin: exactly the uncertain-body structure
    full = ControlTargetingModel(p)
    model = TaweControlModel(p)
    theta = _true_hand_params(p)
    rng = np.random.default_rng(0)
    for _ in range(3):
        rho = rng.uniform([-0.8, -0.5], [0.8, 0.3])
        rd = rng.uniform(-1.5, 1.5, 2)
        zeta, zeta_dot = rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2)
        model.update(rho, rd)
        mt = model.terms(0.0, zeta, zeta_dot)
        T = full.evaluate(rho, rd)
        expected = T.M_ct @ zeta_dot + T.C_ct @ zeta + T.g_ct
        np.testing.assert_allclose(mt.known + mt.J_p.T @ theta, expected, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(mt.J_w, 0.5 * T.J_u_exo)


def test_iorac_tracks_on_the_constrained_plant() -> None:
    """Fig. 4.13's set-up in miniature: known kinematics, hand unknown (p̂ = 0 at start), no
    disturbance, IO-RAC at 250 Hz on the constrained 1 kHz plant: tracking within 0.2° and
    |u_exo| below the 2 N·m torque ceiling."""
    from tawe_engine.control.controllers import ControllerConfig, TrackingController
    from tawe_engine.dynamics.plant import PlantConfig, TawePlant, UserPIDGains
    from tawe_engine.signals import quasi_periodic

    p = hand_at_frame_origin()
    ref = quasi_periodic(np.random.default_rng(0), [list(np.linspace(0.2, 0.4, 10))] * 2, [0.4, 0.2], normalize_peak=False)
    r_of = ref.derivatives

    plant = TawePlant(p, config=PlantConfig(user_pid=UserPIDGains(enabled=False)))
    r0 = r_of(0.0)
    plant.reset(r0[0], r0[1])
    model = TaweControlModel(p)
    gi = (1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 1.0, 1.0, 1.0)
    ctl = TrackingController(ControllerConfig(kind="iorac", k_eps=(4.0, 4.0), k_chi=(0.25, 0.25), c_r1=2.0, gamma_inv=gi), n_p=10)
    errs, u_max = [], 0.0
    for k in range(2500):  # 10 s
        t = k / 250.0
        model.update(plant.q[:2], plant.qd[:2])
        u = ctl.step(t, plant.q[:2], plant.qd[:2], *r_of(t), model)
        u_max = max(u_max, float(np.max(np.abs(u))))
        plant.set_inputs(u_act=u)
        plant.step(4)
        errs.append(plant.q[:2] - r_of(plant.t)[0])
    e = np.array(errs)
    assert np.degrees(np.max(np.abs(e[500:]))) < 0.2
    assert u_max < 2.0


@pytest.mark.cross_cpu
def test_fast_form_equals_the_reference_step_by_step() -> None:
    """The numba kernels (tawe_model_kernel) against the numpy reference along a tremorous
    trajectory: every term of every cycle to 1e-9 relative."""
    from tawe_engine.kinematics.wrist import WristModel

    rng = np.random.default_rng(11)
    for kind in ("frtw", "ellipsoidal"):
        fast = TaweControlModel(wrist=WristModel(kind))
        ref = TaweControlModel(wrist=WristModel(kind), fast=False)
        for k in range(60):
            t = k / 250.0
            rho = np.array([0.5 * np.sin(1.3 * t) + 0.02 * np.sin(31 * t), 0.25 * np.sin(0.9 * t + 1) + 0.01 * np.sin(27 * t)])
            rho_dot = np.array(
                [0.65 * np.cos(1.3 * t) + 0.62 * np.cos(31 * t), 0.225 * np.cos(0.9 * t + 1) + 0.27 * np.cos(27 * t)]
            )
            fast.update(rho, rho_dot)
            ref.update(rho, rho_dot)
            zeta, zeta_dot = rng.normal(size=2), rng.normal(size=2) * 10
            a, b = fast.terms(t, zeta, zeta_dot), ref.terms(t, zeta, zeta_dot)
            for name in ("known", "J_p", "J_u", "J_w"):
                x, y = getattr(a, name), getattr(b, name)
                np.testing.assert_allclose(
                    x, y, rtol=1e-9, atol=1e-9 * (1.0 + float(np.max(np.abs(y)))), err_msg=f"{kind} {name} k={k}"
                )
        np.testing.assert_allclose(fast._q, ref._terms.q, atol=1e-10)


def test_transparent_carries_the_device_alone() -> None:
    """The sham law (kind "transparent"): u_exo maps the known bodies' own C_ct ẏ + g_ct at the
    measured state (ζ = ẏ, ζ̇ = 0) to the servos, whatever the reference; no feedback, no p̂ update."""
    from tawe_engine.control.controllers import ControllerConfig, TrackingController

    p = hand_at_frame_origin()
    known = TaweControlModel(p).params_known  # the exoskeleton without the hand
    full = ControlTargetingModel(known)
    model = TaweControlModel(p)
    ctl = TrackingController(ControllerConfig(kind="transparent"), n_p=10)
    rng = np.random.default_rng(3)
    p_hat0 = ctl.p_hat.copy()
    for _ in range(4):
        rho, rd = rng.uniform([-0.8, -0.5], [0.8, 0.3]), rng.uniform(-1.5, 1.5, 2)
        model.update(rho, rd)
        T = full.evaluate(rho, rd)
        expected = np.linalg.solve(T.J_u_exo.T, T.C_ct @ rd + T.g_ct)
        for r in (np.zeros(2), rng.uniform(-1, 1, 2)):  # the reference plays no part
            u = ctl.step(0.0, rho, rd, r, rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2), model)
            np.testing.assert_allclose(u, expected, rtol=1e-5, atol=1e-8)
        assert np.all(ctl.last["u_fb"] == 0.0)
    np.testing.assert_array_equal(ctl.p_hat, p_hat0)  # nothing adapts
