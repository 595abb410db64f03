"""The constrained plant (eq. B.7-B.9) against the reduced model (eq. 2.36-2.45), and the
properties the text relies on: M SPD, Ṁ − 2C skew-symmetric, energy conservation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent, UserPIDGains
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.errors import ConfigError, SimulationError
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

KINDS = ["frtw", "fwtr", "wrwr", "ellipsoidal"]
NO_PID = PlantConfig(user_pid=UserPIDGains(enabled=False))


@pytest.mark.cross_cpu
@pytest.mark.parametrize("kind", KINDS)
def test_plant_and_reduced_model_agree_on_accelerations(kind: str) -> None:
    rng = np.random.default_rng(11)
    w = WristModel(kind)
    model = ControlTargetingModel(wrist=w)
    plant = TawePlant(wrist=w, config=NO_PID)
    for _ in range(5):
        rho = rng.uniform([-1.0, -0.6], [1.0, 0.4])
        rd = rng.uniform(-2.0, 2.0, 2)
        ue = rng.uniform(-1.0, 1.0, 2)
        uw = rng.uniform(-0.5, 0.5, 2)
        T = model.evaluate(rho, rd)
        plant.reset(rho, rd)
        plant.set_inputs(u_act=ue, u_wrist=uw)
        xd = plant.evaluate()
        np.testing.assert_allclose(xd[8:10], T.accel(uw, ue), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(plant.qd, T.Lambda @ rd, atol=1e-12)  # q̇ = Λ ρ̇ (eq. 2.30)


@pytest.mark.parametrize("kind", ["frtw", "ellipsoidal"])
def test_reduced_model_structure(kind: str) -> None:
    model = ControlTargetingModel(wrist=WristModel(kind))
    rng = np.random.default_rng(2)
    for _ in range(5):
        rho = rng.uniform([-1.0, -0.6], [1.0, 0.4])
        rd = rng.uniform(-2.0, 2.0, 2)
        T = model.evaluate(rho, rd)
        np.testing.assert_allclose(T.M_ct, T.M_ct.T, atol=1e-15)
        assert np.linalg.eigvalsh(T.M_ct).min() > 1e-4  # SPD, hand-scale inertia (kg m²)
        eps = 1e-6
        Md = (model.evaluate(rho + eps * rd, rd).M_ct - model.evaluate(rho - eps * rd, rd).M_ct) / (2 * eps)
        N = Md - 2.0 * T.C_ct
        assert np.max(np.abs(N + N.T)) < 1e-7 * max(1.0, np.max(np.abs(Md)))
        np.testing.assert_allclose(T.Lambda[:2], np.eye(2))


def test_gravity_load_is_the_hand_weight_at_rest() -> None:
    """At rest the reduced gravity term equals the static joint torques that hold the system."""
    model = ControlTargetingModel()
    T = model.evaluate(np.zeros(2))
    plant = TawePlant(config=NO_PID)
    plant.reset(np.zeros(2))
    plant.set_inputs(u_wrist=T.g_ct)
    xd = plant.evaluate()
    np.testing.assert_allclose(xd[8:10], 0.0, atol=1e-9)
    # order of magnitude: 0.656 kg hand, COM a few cm from the wrist
    assert 0.05 < abs(T.g_ct[0]) < 1.0


@pytest.mark.cross_cpu
@pytest.mark.parametrize("kind", KINDS)
def test_energy_is_conserved_without_damping_and_inputs(kind: str) -> None:
    """Settle the hanging hand with damping, then swing it undamped: total energy stays put."""
    w = WristModel(kind)
    settle = TawePlant(wrist=w, config=NO_PID)
    settle.reset([0.0, 0.0])
    settle.step(4000)
    rho = settle.q[:2].copy()
    plant = TawePlant(TaweParams(b_wrist=0.0, b_exo=0.0), w, config=NO_PID)
    plant.reset(rho, [1.0, 0.5])
    T0, V0 = plant.energy()
    E0 = T0 + V0
    drift = 0.0
    for _ in range(20):  # 2 s
        plant.step(100)
        drift = max(drift, abs(sum(plant.energy()) - E0))
        assert np.max(np.abs(plant.constraint_residual)) < 1e-8
    assert T0 > 1e-3  # a real swing: millijoules of kinetic energy exchanged
    assert drift < 1e-8  # J


def test_damping_dissipates() -> None:
    plant = TawePlant(config=NO_PID)
    plant.reset([0.2, -0.1], [0.3, 0.2])
    E = [sum(plant.energy())]
    for _ in range(10):
        plant.step(100)
        E.append(sum(plant.energy()))
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(E))


def test_user_pid_holds_the_hand_and_tracks() -> None:
    f = np.array([[0.3], [0.2]])
    exc = Excitation(ref_freq_hz=f, ref_a=np.array([[0.3], [0.1]]), ref_b=np.zeros((2, 1)))
    plant = TawePlant(excitation=exc)
    plant.reset([0.0, 0.0], exc.reference(0.0)[1])
    err = []
    for _ in range(1000):
        plant.step(4)
        err.append(plant.q[:2] - exc.reference(plant.t)[0])
    e = np.abs(np.array(err[250:]))
    assert np.max(e) < np.radians(3.0)


@pytest.mark.cross_cpu
def test_tremor_torque_and_determinism() -> None:
    exc = Excitation(tremor=(TremorComponent(0, 5.0, 0.2, sweep_hz=1.0, sweep_period_s=4.0),))
    runs = []
    for _ in range(2):
        plant = TawePlant(excitation=exc)
        plant.reset([0.0, 0.0])
        plant.step(2000)
        runs.append(plant.x.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0][:2])) > 1e-3  # the tremor moved the wrist


def test_invalid_config_and_divergence_are_reported() -> None:
    with pytest.raises(ConfigError, match="plant_rate_hz"):
        PlantConfig(rate_hz=10.0)
    with pytest.raises(ConfigError, match="kp"):
        UserPIDGains(kp=(-1.0, 1.0))
    plant = TawePlant(config=NO_PID)
    plant.reset([0.3, -0.1])
    plant.set_inputs(u_act=np.array([np.nan, 0.0]))
    with pytest.raises(SimulationError, match=r"integration failed at t = 0\.0000 s"):
        plant.step(10)


# The folded evaluation and a fresh one are two differently compiled paths (the evaluation inlined
# into the RK4 kernel, or called on its own): LLVM may contract a*b+c into an FMA or reassociate in
# one and not the other, and which it does depends on the CPU numba compiles for (an AMD EPYC
# without AVX-512 differed by 4.5e-13 on accelerations of order 1e2 where this machine matched bit
# for bit). They must agree to a few ulps of the values' size, not to the bit.
FOLD_RTOL = 1e-11
FOLD_ATOL = 1e-12


def _close(a: np.ndarray, b: np.ndarray) -> None:
    scale = max(1.0, float(np.max(np.abs(b)))) if np.size(b) else 1.0
    np.testing.assert_allclose(a, b, rtol=FOLD_RTOL, atol=FOLD_ATOL * scale)


@pytest.mark.cross_cpu
def test_the_evaluation_folded_into_the_step_equals_a_fresh_one() -> None:
    exc = Excitation(tremor=(TremorComponent(0, 5.0, 0.2),))
    folded, fresh = TawePlant(excitation=exc), TawePlant(excitation=exc)
    for p in (folded, fresh):
        p.reset([0.1, -0.05])
    for k in range(25):
        u = np.array([0.3 * np.sin(0.2 * k), -0.2])
        folded.set_inputs(u_act=u)
        fresh.set_inputs(u_act=u)
        folded.step(4, evaluate_end=True)
        fresh.step(4)
        xd_folded, xd_fresh = folded.evaluate(), fresh.evaluate()  # the first is served from the step
        _close(folded.x, fresh.x)
        _close(xd_folded, xd_fresh)
        for a, b in zip(folded.data.arrays()[:9], fresh.data.arrays()[:9], strict=True):  # R, quat, p, w, v, Jw, Jv, aw, av
            _close(a, b)
        _close(folded.user_reference, fresh.user_reference)
        fresh.x[:] = folded.x  # compare one step at a time: differences must not accumulate either way
    # a changed input or a written state is never served from the cache
    folded.set_inputs(u_act=np.array([1.0, 1.0]))
    fresh.set_inputs(u_act=np.array([1.0, 1.0]))
    _close(folded.evaluate(), fresh.evaluate())
    folded.step(4, evaluate_end=True)
    fresh.step(4)
    folded.x[3] += 1e-3
    fresh.x[:] = folded.x
    cached = folded.evaluate()
    _close(cached, fresh.evaluate())
    assert not np.allclose(cached, xd_folded)  # recomputed after the write, not the old cached value
