"""The WKI of ch. 3: exact Jacobians, fast form = filterpy reference, identification, robustness."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.wki_data import D_A1, D_A2, XI_A1, ReferenceModel, synthesize
from tawe_engine import geometry as geo
from tawe_engine.errors import ConfigError
from tawe_engine.estimation.wki import WKIConfig, WKIReference, WristKinematicsIdentifier
from tawe_engine.estimation.wki_model import kappa_of_quat, wki_observe, wki_predict_kappa

SIMPLE = WKIConfig(model="simplified", sparsity=False)


def _observe(cfg: WKIConfig, x: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    L = cfg.layout
    h = np.zeros(cfg.n_obs)
    H = np.zeros((cfg.n_obs, L.n))
    wki_observe(x, d, L.ints(), *cfg.sparse_weights(), cfg.c_sp, cfg.c_sp0, cfg.sparsity, h, H)
    return h, H


def test_state_and_parameter_counts() -> None:
    full = WristKinematicsIdentifier(WKIConfig())
    assert (full.n_parameters, full.n_states) == (113, 119)  # the text's 119 (sec. 3.3.3)
    simple = WristKinematicsIdentifier(SIMPLE)
    assert (simple.n_parameters, simple.n_states) == (11, 17)


@pytest.mark.cross_cpu
@pytest.mark.parametrize("cfg", [WKIConfig(), SIMPLE, WKIConfig(flc_order=1)], ids=["full", "simplified", "order1"])
def test_observation_jacobian_is_exact(cfg: WKIConfig) -> None:
    rng = np.random.default_rng(0)
    L = cfg.layout
    x = rng.normal(0.0, 0.01, L.n)
    x[0:4] = geo.quat_normalize([0.95, 0.1, -0.2, 0.1])
    x[4] = 0.7
    x[L.i_kappa : L.i_kappa + 3] = [0.4, 0.1, -0.3]
    d = np.array([0.01, 0.15, 0.02])
    _, H = _observe(cfg, x, d)
    eps = 1e-7
    for i in range(L.n):
        e = np.zeros(L.n)
        e[i] = eps
        col = (_observe(cfg, x + e, d)[0] - _observe(cfg, x - e, d)[0]) / (2 * eps)
        np.testing.assert_allclose(H[:, i], col, atol=2e-6 * max(1.0, np.max(np.abs(col))), err_msg=f"column {i}")


@pytest.mark.cross_cpu
def test_linearize_gives_the_model_queries_and_a_translation_jacobian_that_is_exact() -> None:
    """linearize() is what predict_d_a_end and constraint_residual read; eq. 3.15 is linear in
    d_a,1, d_a,2, D_lin and D_FLC, so its rows there predict any change of them exactly."""
    rng = np.random.default_rng(4)
    w = WristKinematicsIdentifier(WKIConfig())
    L = w.layout
    w.x[: L.n_params] = rng.normal(0.0, 0.01, L.n_params)
    w.x[0:4] = geo.quat_normalize([0.95, 0.1, -0.2, 0.1])
    x0 = w.x.copy()
    q = geo.quat_normalize([0.9, -0.2, 0.3, 0.1])
    d = np.array([0.01, 0.15, 0.02])
    h, H = w.linearize(q, d)
    np.testing.assert_array_equal(w.x, x0)  # no update
    np.testing.assert_allclose(h[1:4], w.predict_d_a_end(q) - d, atol=1e-15)
    assert h[0] == w.constraint_residual(q)
    dx = rng.normal(0.0, 0.02, L.n_params - L.i_da1)
    w.x[L.i_da1 : L.n_params] += dx
    np.testing.assert_allclose(w.predict_d_a_end(q) - d, h[1:4] + H[1:4, L.i_da1 : L.n_params] @ dx, atol=1e-14)


@pytest.mark.cross_cpu
def test_prediction_jacobians_are_exact() -> None:
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = geo.quat_normalize(rng.normal(size=4))
        e = geo.quat_normalize(rng.normal(size=4))
        k = np.empty(3)
        Ga = np.empty((3, 4))
        Ge = np.empty((3, 4))
        wki_predict_kappa(a, e, k, Ga, Ge)
        np.testing.assert_allclose(k, geo.quat_to_euler_zyx(geo.quat_mul(geo.quat_conj(a), e)), atol=1e-12)
        for q, G, which in ((a, Ga, 0), (e, Ge, 1)):
            for i in range(4):
                dq = np.zeros(4)
                dq[i] = 1e-7
                kp, km = np.empty(3), np.empty(3)
                args_p = (q + dq, e) if which == 0 else (a, q + dq)
                args_m = (q - dq, e) if which == 0 else (a, q - dq)
                wki_predict_kappa(*args_p, kp, np.empty((3, 4)), np.empty((3, 4)))
                wki_predict_kappa(*args_m, km, np.empty((3, 4)), np.empty((3, 4)))
                np.testing.assert_allclose((kp - km) / 2e-7, G[:, i], atol=1e-6)
    # the Euler map is scale-invariant in its quaternion argument
    k1, k2 = np.empty(3), np.empty(3)
    q = geo.quat_normalize([0.9, 0.2, -0.3, 0.1])
    kappa_of_quat(q, k1, np.empty((3, 4)))
    kappa_of_quat(2.0 * q, k2, np.empty((3, 4)))
    np.testing.assert_allclose(k1, k2, atol=1e-14)


@pytest.mark.cross_cpu
@pytest.mark.parametrize(
    "cfg,n",
    [
        (SIMPLE, 300),
        (WKIConfig(sparsity=True), 600),
        (WKIConfig(sparsity=False), 300),
        (WKIConfig(sparsity=False, secondary_release_steps=120), 200),
    ],
    ids=["simplified", "full-sp", "full-ekf", "full-staged"],
)
def test_fast_form_equals_filterpy_reference(cfg: WKIConfig, n: int) -> None:
    """Step by step. The full SP-EKF started from zero amplifies round-off (its f_sp Jacobian is
    very steep near zero, a_sp²/c_sp ≈ 1e7): the two forms part after about 700 steps, so that
    case is compared over its first 600."""
    rng = np.random.default_rng(2)
    _, xi, d = synthesize(ReferenceModel("wrwr", 2), rng, n)
    fast, ref = WristKinematicsIdentifier(cfg), WKIReference(cfg)
    for k in range(n):
        fast.step(xi[k], d[k])
        ref.step(xi[k], d[k])
        np.testing.assert_allclose(fast.x, ref.x, atol=1e-10, rtol=1e-8, err_msg=f"step {k}")
        sd = np.sqrt(np.maximum(np.diag(ref.P), 1e-300))
        rel = np.abs(fast.P - ref.P) / np.outer(sd, sd)
        assert np.max(rel[np.outer(sd, sd) > 1e-290]) < 1e-7, f"step {k}"


@pytest.mark.parametrize("rotation,c_target,tol", [("frtw", 1.0, 0.05), ("fwtr", -1.0, 0.2), ("wrwr", -0.5, 0.2)])
def test_simplified_model_classifies_the_wrist(rotation: str, c_target: float, tol: float) -> None:
    """Fig. 3.6: zero initial guesses, 3·10⁴ noise-free steps, ±55°/±25° motion."""
    rng = np.random.default_rng(5)  # docs/wki.md: five other motions give the same classes
    _, xi, d = synthesize(ReferenceModel(rotation, 1), rng, 30000)
    w = WristKinematicsIdentifier(SIMPLE)
    for k in range(30000):
        est = w.step(xi[k], d[k])
    assert est.ok
    assert abs(est.c_xi - c_target) <= tol
    assert np.linalg.norm(est.d_a1 - D_A1) < 1e-4 and np.linalg.norm(est.d_a2 - D_A2) < 1e-4
    # FRTW is exact in z-y-x angles; for the others the identified W1 frame differs slightly
    xi_tol = 0.01 if rotation == "frtw" else 0.05
    assert min(np.linalg.norm(est.xi_a1 - XI_A1), np.linalg.norm(est.xi_a1 + XI_A1)) < xi_tol
    assert w.covariance_is_spd()


def test_rejects_bad_input_and_leaves_the_state_alone() -> None:
    w = WristKinematicsIdentifier(WKIConfig())
    rng = np.random.default_rng(3)
    _, xi, d = synthesize(ReferenceModel("frtw", 1), rng, 50)
    for k in range(50):
        w.step(xi[k], d[k])
    x0, P0 = w.x.copy(), w.P.copy()
    for bad_xi, bad_d, why in (
        (np.array([np.nan, 0, 0, 0.0]), d[0], "non-finite"),
        (xi[0], np.array([0.0, np.inf, 0.0]), "non-finite"),
        (xi[0] * 1.2, d[0], "not unit"),
        (np.zeros(4), d[0], "not unit"),
    ):
        est = w.step(bad_xi, bad_d)
        assert not est.ok and why in est.status
        np.testing.assert_array_equal(w.x, x0)
        np.testing.assert_array_equal(w.P, P0)
    # a small deviation from unit norm is normalized and accepted
    est = w.step(xi[0] * 1.01, d[0])
    assert est.ok
    with pytest.raises(ConfigError, match=r"wki\.step"):
        w.step(np.zeros(3), d[0])


def test_covariance_stays_spd() -> None:
    rng = np.random.default_rng(4)
    _, xi, d = synthesize(ReferenceModel("fwtr", 3), rng, 20000)
    noise = np.random.default_rng(5)
    w = WristKinematicsIdentifier(WKIConfig())
    for k in range(20000):
        q = geo.quat_normalize(xi[k] + noise.normal(0, 2e-3, 4))
        w.step(q, d[k] + noise.normal(0, 5e-4, 3))
    assert w.rejected == 0
    assert w.covariance_is_spd()


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match=r"wki\.model"):
        WKIConfig(model="huge")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"wki\.r_sp"):
        WKIConfig(r_sp=0.0)
    with pytest.raises(ConfigError, match="xi_a1_0"):
        WKIConfig(xi_a1_0=(2.0, 0.0, 0.0, 0.0))


def test_wki_from_the_exoskeleton_encoders() -> None:
    """End to end: the simulated TAWE plant moves the wrist (user PID), the six exo joint angles
    give ξ_a,end and d_a,end by forward kinematics (eq. 3.29), and the simplified WKI recovers the
    published subject: d_a,1 = l11, d_a,2 = l12, ξ_a,1 = Ω(rf1Dev) (FRTW plant, c_ξ ≈ 1)."""
    from tawe_engine.dynamics.plant import Excitation, TawePlant
    from tawe_engine.kinematics.tawe_chain import ExoForwardKinematics
    from tawe_engine.params import TaweParams
    from tawe_engine.signals import quasi_periodic

    ref = quasi_periodic(np.random.default_rng(3), [list(np.linspace(0.13, 0.5, 6))] * 2, [1.0, 0.5])
    exc = Excitation(ref_freq_hz=ref.freq_hz, ref_a=ref.a, ref_b=ref.b)
    plant = TawePlant(excitation=exc)
    r0, rd0, _ = exc.reference(0.0)
    plant.reset(r0, rd0)
    fk = ExoForwardKinematics(plant.tree)
    w = WristKinematicsIdentifier(SIMPLE)
    i_hand = plant.tree.index["arm_imu2"]
    for k in range(30000):
        plant.step(4)
        xi, d = fk.measure(plant.q[2:])
        if k % 5000 == 0:  # on the closed chain the exo measures the hand IMU pose
            plant.evaluate()
            np.testing.assert_allclose(d, plant.data.p[i_hand], atol=1e-9)
        est = w.step(xi, d)
    p = TaweParams()
    np.testing.assert_allclose(est.d_a1, p.l11, atol=2e-5)
    np.testing.assert_allclose(est.d_a2, p.l12, atol=2e-5)
    q_true = geo.euler_zyx_to_quat(p.rf1Dev)
    assert min(np.linalg.norm(est.xi_a1 - q_true), np.linalg.norm(est.xi_a1 + q_true)) < 0.005
    assert abs(est.c_xi - 1.0) < 0.1
