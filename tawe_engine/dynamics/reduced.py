"""The control-targeting model (eq. 2.36-2.45): reduced dynamics in the wrist coordinates.

    M_ct ρ̈ = −C_ct ρ̇ − g_ct + u_wrist + J_u,exoᵀ u_exo                      (eq. 2.45)

with q = [ρ; q_exo] on the closed chain, q̇ = Λ ρ̇, Λ = [I₂; −J_dep⁻¹ J_indep] (eq. 2.23, 2.30):

    M_ct = Λᵀ M Λ,  C_ct = Λᵀ C Λ + Λᵀ M Λ̇,  g_ct = −Λᵀ (Q_g − B q̇),  J_u,exo = Λ[exo 1-2, :]

M and C are assembled here a second time, in plain numpy, straight from eq. B.4-B.5
(C_j = J_l,jᵀ J̇_r,j + J_ω,iᵀ skew(ω_i) Ω_i Φ_j Ω_iᵀ J_ω,i), so that this model and the
constrained plant of :mod:`tawe_engine.dynamics.plant` (numba, Lagrange multipliers) are
independent code paths that the tests and ``tawe experiment crosscheck`` compare. J̇_r and Λ̇
come from central differences along q̇ (step ε·q̇ with ε = 1e-6 s, error O(ε²)).

The model is built from any :class:`TaweParams` and :class:`WristModel`, so the controller can
use identified kinematics (d_a,1, ξ_a,1, d_a,2 and the wrist regression of ch. 3) and its own
estimate of the hand inertia.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tawe_engine.kinematics.closure import ChainClosure
from tawe_engine.kinematics.tawe_chain import ACTUATED_Q, EXO_Q, N_Q, WRIST_Q, build_tawe_tree
from tawe_engine.kinematics.tree import TreeData, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams, inertia_matrix

__all__ = ["ControlTargetingModel", "ReducedTerms", "neutral_inertia"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ReducedTerms:
    """Terms of eq. 2.45 at one wrist state; M_ct, C_ct (2,2), g_ct (2,), J_u_exo (2,2)
    (rows: servo joints 1, 2; columns: [wfe, rud]), Lambda and Lambda_dot (8,2), closed-chain q, qd (8,)."""

    M_ct: Array
    C_ct: Array
    g_ct: Array
    J_u_exo: Array
    Lambda: Array
    Lambda_dot: Array
    q: Array
    qd: Array

    def accel(self, u_wrist: Array, u_exo: Array) -> Array:
        """ρ̈ from eq. 2.45 for wrist torques u_wrist (2,) and servo torques u_exo (2,)."""
        rho_dot = self.qd[list(WRIST_Q)]
        rhs = -self.C_ct @ rho_dot - self.g_ct + np.asarray(u_wrist) + self.J_u_exo.T @ np.asarray(u_exo)
        return np.asarray(np.linalg.solve(self.M_ct, rhs), dtype=np.float64)


class ControlTargetingModel:
    """Evaluates eq. 2.36-2.45 for given kinematics and inertial parameters.

    params: geometry and bodies (use ``TaweParams.with_hand`` for an estimated hand);
    wrist: the wrist model (true or identified); damping: include B q̇ in g_ct.
    """

    def __init__(
        self, params: TaweParams | None = None, wrist: WristModel | None = None, *, damping: bool = True, fd_eps: float = 1e-6
    ):
        self.params = params or TaweParams()
        self.wrist = wrist or WristModel("frtw")
        self.tree = build_tawe_tree(self.params, self.wrist)
        self.closure = ChainClosure(self.tree)
        self._data = TreeData(self.tree)
        self._bodies = [
            (self.tree.index[b.frame], b.mass, inertia_matrix(b.inertia), b.gravity_accel)
            for b in self.params.bodies
            if b.mass > 0.0
        ]
        self._b = np.array([self.params.b_wrist] * 2 + [self.params.b_exo] * 6) if damping else np.zeros(N_Q)
        self.fd_eps = fd_eps

    def _kin(self, q: Array, qd: Array) -> TreeData:
        d = self._data
        tree_kinematics(*self.tree.arrays(), q, qd, *d.arrays())
        return d

    def _jacobians(self, q: Array) -> list[tuple[Array, Array, Array]]:
        d = self._kin(q, np.zeros(N_Q))
        return [(d.Jv[i].copy(), d.Jw[i].copy(), d.R[i].copy()) for i, *_ in self._bodies]

    def mass_coriolis_gravity(self, q: Array, qd: Array) -> tuple[Array, Array, Array]:
        """Full-coordinate M (8,8), C (8,8) (eq. B.5) and Q_g (8,) by the direct formulas."""
        eps = self.fd_eps
        Jp = self._jacobians(q + eps * qd)
        Jm = self._jacobians(q - eps * qd)
        d = self._kin(q, qd)
        M = np.zeros((N_Q, N_Q))
        C = np.zeros((N_Q, N_Q))
        Qg = np.zeros(N_Q)
        for k, (i, m, Phi, gacc) in enumerate(self._bodies):
            Jd, Jo, R = d.Jv[i], d.Jw[i], d.R[i]
            Iw = R @ Phi @ R.T
            Jr = np.vstack([Jd, Jo])  # eq. B.4
            Jl = np.vstack([m * Jd, Iw @ Jo])
            Jr_dot = (np.vstack(Jp[k][:2]) - np.vstack(Jm[k][:2])) / (2.0 * eps)
            M += Jl.T @ Jr  # eq. B.5
            omega = d.w[i]
            S = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
            C += Jl.T @ Jr_dot + Jo.T @ S @ Iw @ Jo  # eq. B.5
            Qg += Jd.T @ np.array([0.0, 0.0, -m * gacc])
        return 0.5 * (M + M.T), C, Qg

    def null_space(self, q: Array) -> Array:
        """Λ (8, 2) with q̇ = Λ ρ̇ on the constraint manifold (eq. 2.23)."""
        _, J, _ = self.closure.evaluate(q, np.zeros(N_Q))
        Jd = J[:, list(EXO_Q)]
        Ji = J[:, list(WRIST_Q)]
        L = np.zeros((N_Q, 2))
        L[list(WRIST_Q), :] = np.eye(2)
        L[list(EXO_Q), :] = -np.linalg.solve(Jd, Ji)
        return L

    def evaluate(self, rho: Array, rho_dot: Array | None = None, *, guess: Array | None = None) -> ReducedTerms:
        """Close the chain at (ρ, ρ̇) and return the terms of eq. 2.45."""
        rd = np.zeros(2) if rho_dot is None else np.asarray(rho_dot, dtype=float)
        res = self.closure.solve(np.asarray(rho, dtype=float), rd, guess=guess)
        q, qd = res.q, res.qd
        M, C, Qg = self.mass_coriolis_gravity(q, qd)
        L = self.null_space(q)
        eps = self.fd_eps
        L_dot = (self.null_space(q + eps * qd) - self.null_space(q - eps * qd)) / (2.0 * eps)
        M_ct = L.T @ M @ L  # eq. 2.37
        C_ct = L.T @ C @ L + L.T @ M @ L_dot  # eq. 2.43a
        g_ct = -L.T @ (Qg - self._b * qd)  # eq. 2.43a (generalized force as −g)
        J_u_exo = L[list(ACTUATED_Q), :].copy()  # eq. 2.44
        return ReducedTerms(
            M_ct=0.5 * (M_ct + M_ct.T), C_ct=C_ct, g_ct=g_ct, J_u_exo=J_u_exo, Lambda=L, Lambda_dot=L_dot, q=q, qd=qd
        )


def neutral_inertia(params: TaweParams, wrist: WristModel) -> tuple[float, float]:
    """The diagonal of M_ct (kg·m², [wfe, rud]) at the neutral pose ρ = 0: the inertia each DOF
    shows to a torque, used where a per-DOF model suffices (the BMFLC's phase compensation, the
    wrist-angle observer)."""
    T = ControlTargetingModel(params, wrist).evaluate(np.zeros(2))
    return (float(T.M_ct[0, 0]), float(T.M_ct[1, 1]))
