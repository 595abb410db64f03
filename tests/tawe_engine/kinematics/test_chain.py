"""Recursive kinematics (eq. B.2), the closed chain (eq. 2.19-2.24) and the WKMT (Table 3.1)."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine import geometry as geo
from tawe_engine.errors import ClosureError
from tawe_engine.kinematics.closure import ChainClosure
from tawe_engine.kinematics.tawe_chain import build_tawe_tree
from tawe_engine.kinematics.tree import TreeData, tree_kinematics
from tawe_engine.kinematics.wkmt import (
    wkmt_forward,
    wkmt_jacobian,
    wkmt_measurement,
    wkmt_measurement_two_imus,
    wkmt_unmeasured_angles,
)
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams


def _kin(tree, q, qd):  # type: ignore[no-untyped-def]
    d = TreeData(tree)
    tree_kinematics(*tree.arrays(), q, qd, *d.arrays())
    return d


def test_closed_at_zero_to_published_accuracy() -> None:
    """DESIGN.md: at q = 0 hand IMU (A2) and exo IMU2 (E2) coincide to 0.009 mm and 6e-5 rad."""
    tree = build_tawe_tree()
    d = _kin(tree, np.zeros(8), np.zeros(8))
    a, e = tree.index["arm_imu2"], tree.index["exo_imu2"]
    assert np.linalg.norm(d.p[a] - d.p[e]) < 1.0e-5
    rel = d.R[a].T @ d.R[e]
    angle = np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))
    assert angle < 7e-5
    # the hand IMU sits where the sheet's chain puts it: l11 + Ω(rf1Dev)·l12 in IMU1 axes
    p = TaweParams()
    np.testing.assert_allclose(d.p[a], np.add(p.l11, geo.euler_zyx_to_matrix(p.rf1Dev) @ np.asarray(p.l12)), atol=1e-15)


@pytest.mark.cross_cpu
@pytest.mark.parametrize("kind", ["frtw", "ellipsoidal", "wrwr"])
def test_jacobians_and_bias_match_finite_differences(kind: str) -> None:
    tree = build_tawe_tree(wrist=WristModel(kind))
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.5, 0.5, 8)
    qd = rng.uniform(-1.0, 1.0, 8)
    d = _kin(tree, q, qd)
    h = 1e-6
    for i in range(8):
        e = np.zeros(8)
        e[i] = h
        dp, dm = _kin(tree, q + e, qd), _kin(tree, q - e, qd)
        np.testing.assert_allclose((dp.p - dm.p) / (2 * h), d.Jv[:, :, i], atol=1e-8)
        W = np.einsum("fij,fkj->fik", (dp.R - dm.R) / (2 * h), d.R)
        np.testing.assert_allclose(np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], 1), d.Jw[:, :, i], atol=1e-8)
    np.testing.assert_allclose(d.w, np.einsum("fij,j->fi", d.Jw, qd), atol=1e-14)
    np.testing.assert_allclose(d.v, np.einsum("fij,j->fi", d.Jv, qd), atol=1e-14)
    dt = 1e-5
    dp, dm = _kin(tree, q + dt * qd, qd), _kin(tree, q - dt * qd, qd)
    np.testing.assert_allclose((dp.w - dm.w) / (2 * dt), d.aw, atol=1e-7)
    np.testing.assert_allclose((dp.v - dm.v) / (2 * dt), d.av, atol=1e-7)
    for f in range(tree.n_frames):
        np.testing.assert_allclose(geo.quat_to_matrix(d.quat[f]), d.R[f], atol=1e-12)


@pytest.mark.parametrize("kind", ["frtw", "fwtr", "wrwr", "ellipsoidal"])
def test_closure_solves_and_differentiates(kind: str) -> None:
    cc = ChainClosure(build_tawe_tree(wrist=WristModel(kind)))
    rho = np.array([0.6, -0.3])
    rd = np.array([0.4, 0.25])
    rdd = np.array([-1.0, 2.0])
    res = cc.solve(rho, rd, rdd)
    psi, J, Jb = cc.evaluate(res.q, res.qd)
    assert np.max(np.abs(psi)) < 1e-10
    np.testing.assert_allclose(J @ res.qd, 0.0, atol=1e-12)  # eq. 2.23
    np.testing.assert_allclose(J @ res.qdd + Jb, 0.0, atol=1e-10)  # eq. 2.24
    dt = 1e-4
    rp = cc.solve(rho + rd * dt + 0.5 * rdd * dt**2, rd + rdd * dt)
    rm = cc.solve(rho - rd * dt + 0.5 * rdd * dt**2, rd - rdd * dt)
    np.testing.assert_allclose((rp.q - rm.q) / (2 * dt), res.qd, atol=2e-6)
    np.testing.assert_allclose((rp.qd - rm.qd) / (2 * dt), res.qdd, atol=2e-5)


def test_closure_outside_reach_names_the_state() -> None:
    """A hand 45 cm from the forearm IMU is beyond the 2 × 12 cm linkage."""
    from dataclasses import replace

    cc = ChainClosure(build_tawe_tree(replace(TaweParams(), l11=(0.0, 0.45, 0.0))))
    with pytest.raises(ClosureError, match=r"cannot close.*rho_wfe=0.2.*rho_rud=0.1"):
        cc.solve(np.array([0.2, 0.1]))
    ok = ChainClosure(build_tawe_tree())
    with pytest.raises(ClosureError, match="not finite"):
        ok.solve(np.array([np.nan, 0.0]))
    # and the solver recovers for a reachable pose afterwards
    assert ok.solve(np.array([0.2, 0.1])).residual < 1e-10


def test_wkmt_recovers_unmeasured_joints_and_translation() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        rho = rng.uniform(-1.2, 1.2, 6)
        R, d = wkmt_forward(rho)
        r5, r6 = wkmt_unmeasured_angles(rho[:4], R)
        np.testing.assert_allclose([r5, r6], rho[4:], atol=1e-10)  # eq. 3.30-3.31
        xi, d2 = wkmt_measurement(rho[:4], geo.matrix_to_quat(R))
        np.testing.assert_allclose(d2, d, atol=1e-12)
        np.testing.assert_allclose(geo.quat_to_matrix(xi), R, atol=1e-12)
        # the two IMUs: the forearm's orientation in the world cancels out
        q_a1 = geo.quat_normalize(rng.normal(size=4))
        xi3, d3 = wkmt_measurement_two_imus(rho[:4], q_a1, geo.quat_mul(q_a1, geo.matrix_to_quat(R)))
        np.testing.assert_allclose(d3, d, atol=1e-12)
        np.testing.assert_allclose(geo.quat_to_matrix(xi3), R, atol=1e-12)
    # Table 3.1 at zero: [1, 4, 3.5] + [−0.3, 0, 0] + [0, 0, 12] + [0, 12, 0] + [0, 0, −2] cm
    np.testing.assert_allclose(wkmt_forward(np.zeros(6))[1], [0.007, 0.16, 0.135], atol=1e-15)


@pytest.mark.cross_cpu
def test_wkmt_jacobian_is_the_derivative_of_the_chain() -> None:
    """Each column of J = [J_v; J_ω] against a central difference of wkmt_forward: the position's
    change, and the rotation's (Ω(ρ + h e_k) Ω(ρ − h e_k)ᵀ ≈ I + 2h [J_ω e_k]×)."""
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(5):
        rho = rng.uniform(-1.5, 1.5, 6)
        R, d, J = wkmt_jacobian(rho)
        R0, d0 = wkmt_forward(rho)
        np.testing.assert_array_equal(R, R0)
        np.testing.assert_array_equal(d, d0)
        for k in range(6):
            e = np.zeros(6)
            e[k] = h
            Rp, dp = wkmt_forward(rho + e)
            Rm, dm = wkmt_forward(rho - e)
            np.testing.assert_allclose(J[:3, k], (dp - dm) / (2 * h), atol=1e-8)
            W = Rp @ Rm.T
            np.testing.assert_allclose(
                J[3:, k], np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / (4 * h), atol=1e-8
            )
