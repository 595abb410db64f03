"""The controller's model of the stationary 4-DOF arm (sec. 4.4.1) with the uncertainty
structure of eq. 4.13, 4.42-4.43.

Known part: links 1-2 with their true properties, links 3-4 with the estimates of Table 4.1 /
parameter sheet §E.2 (mass and inertia at the estimated COM), joint damping. Each uncertain body
i ∈ {3, 4} sits at the origin of its link frame: mass p_ma, diagonal inertia p_mo (link axes)
and a load tetrahedron around the estimated COM whose vertex point masses p_g,1..3 and
p_g,4 = p_ma − Σ p_g (eq. 4.43) carry its weight, so its COM is free. Parameters per body:
[p_ma, p_mo,x, p_mo,y, p_mo,z, p_g,1, p_g,2, p_g,3] (eq. 4.42).

All terms follow eq. B.4-B.5 (M ζ̇ = Σ m J_dᵀJ_d ζ̇ + J_ωᵀ I_w J_ω ζ̇, C ζ = Σ m J_dᵀ J̇_d ζ +
J_ωᵀ I_w J̇_ω ζ + J_ωᵀ [ω]× I_w J_ω ζ), with J̇ by central differences along q̇ (O(ε²)).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from tawe_engine.control.controllers import ModelTerms
from tawe_engine.dynamics.arm4d import ARM4D_NQ, build_arm4d_tree
from tawe_engine.geometry import skew
from tawe_engine.kinematics.tree import TreeData, tree_kinematics
from tawe_engine.params import Arm4DParams, inertia_matrix

__all__ = ["ARM4D_ESTIMATES", "Arm4DControlModel"]

Array = NDArray[np.float64]

# Controller estimates of links 3 and 4 (parameter sheet §E.2): m, inertia, COM
ARM4D_ESTIMATES = {
    3: (
        2.52375,
        (0.2148715, -0.11406219125, 0.00142785825, 0.08824175, -0.00287228875, 0.28579375),
        (-0.0783155, 0.116225, 0.007857),
    ),
    4: (0.671, (0.03027525, 0.32750457525, -0.00365561925, 0.0005335, -0.00573813925, 0.030162), (0.007676, 0.077478, 0.0)),
}
N_PER_BODY = 7


class Arm4DControlModel:
    """ControlModel for the 4-DOF arm; ``uncertain`` lists the links (3 and/or 4) whose
    properties the controller does not know. Call :meth:`update` with (q, q̇) every cycle."""

    n_q = ARM4D_NQ

    def __init__(self, true_params: Arm4DParams | None = None, *, uncertain: tuple[int, ...] = (4,), eps: float = 1e-6) -> None:
        p = true_params or Arm4DParams()
        com = list(p.com)
        masses = list(p.masses)
        inertias = list(p.inertias)
        for link in uncertain:
            m_e, I_e, c_e = ARM4D_ESTIMATES[link]
            masses[link - 1], inertias[link - 1], com[link - 1] = m_e, I_e, c_e
        self.params = replace(p, com=tuple(com), masses=tuple(masses), inertias=tuple(inertias))  # type: ignore[arg-type]
        self.tree = build_arm4d_tree(self.params)
        self.uncertain = tuple(uncertain)
        self.n_p = N_PER_BODY * len(uncertain)
        self.eps = eps
        self._d0, self._dp, self._dm = TreeData(self.tree), TreeData(self.tree), TreeData(self.tree)
        # the known bodies, stacked: frame indices (4,), masses (4,), body-frame inertias (4, 3, 3)
        self._k_idx = np.array([self.tree.index[f"link{k + 1}_com"] for k in range(4)])
        self._k_m = np.array(self.params.masses[:4], dtype=float)
        self._k_Phi = np.stack([inertia_matrix(self.params.inertias[k]) for k in range(4)])
        # per uncertain body: its frame and its load tetrahedron's vertex frames (mpt1..mpt4)
        self._u_idx = [
            (self.tree.index[f"link{link}"], [self.tree.index[f"link{link}_mpt{v}"] for v in range(1, 5)])
            for link in self.uncertain
        ]
        self._eye = np.eye(ARM4D_NQ)
        self.q = np.array(p.q0, dtype=float)
        self.qd = np.zeros(ARM4D_NQ)

    def update(self, q: Array, qd: Array) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.qd = np.asarray(qd, dtype=float).copy()
        tree_kinematics(*self.tree.arrays(), self.q, self.qd, *self._d0.arrays())
        e = self.eps
        z = np.zeros(ARM4D_NQ)
        tree_kinematics(*self.tree.arrays(), self.q + e * self.qd, z, *self._dp.arrays())
        tree_kinematics(*self.tree.arrays(), self.q - e * self.qd, z, *self._dm.arrays())

    def _jac(self, i: Array | int) -> tuple[Array, Array, Array, Array, Array, Array]:
        """Jv, Jw (…, 3, n), J̇v, J̇w (…, 3, n), R (…, 3, 3), ω (…, 3) of frame(s) i at the
        current state (an index array stacks them)."""
        d0, dp, dm, e = self._d0, self._dp, self._dm, self.eps
        return (d0.Jv[i], d0.Jw[i], (dp.Jv[i] - dm.Jv[i]) / (2 * e), (dp.Jw[i] - dm.Jw[i]) / (2 * e), d0.R[i], d0.w[i])

    def terms(self, t: float, zeta: Array, zeta_dot: Array) -> ModelTerms:
        """The known bodies' terms of eq. B.4-B.5 summed over the stacked bodies (the direct
        per-body form is the multibody kernel, tests/tawe_engine/control/test_arm4d_model.py)."""
        g = self.params.g
        Jv, Jw, Jvd, Jwd, R, w = self._jac(self._k_idx)  # (4, 3, n) … (4, 3)
        Iw = R @ self._k_Phi @ R.transpose(0, 2, 1)  # world inertias (4, 3, 3)
        a_v = Jv @ zeta_dot + Jvd @ zeta  # (4, 3)
        a_w = Jw @ zeta_dot + Jwd @ zeta
        L = np.einsum("kij,kj->ki", Iw, Jw @ zeta)  # angular momenta (4, 3)
        h = np.einsum("kij,kj->ki", Iw, a_w) + _cross(w, L)
        known = self.params.c_joint * self.qd + np.einsum("k,kij,ki->j", self._k_m, Jv, a_v)
        known += np.einsum("kij,ki->j", Jw, h) + g * (self._k_m @ Jv[:, 2, :])  # + generalized gravity
        J_p = np.zeros((self.n_p, ARM4D_NQ))
        Jv0 = self._d0.Jv
        for b, (frame, mpt) in enumerate(self._u_idx):
            Jv, Jw, Jvd, Jwd, R, w = self._jac(frame)
            v4 = Jv0[mpt[3]][2]
            row = N_PER_BODY * b
            J_p[row] = Jv.T @ (Jv @ zeta_dot + Jvd @ zeta) + g * v4  # p_ma (with p_g,4 = p_ma − Σ)
            # a unit moment about each link axis r = R[:, ax]: world inertia r rᵀ (columns of R)
            s_a = R.T @ (Jw @ zeta_dot + Jwd @ zeta)
            s_z = R.T @ (Jw @ zeta)
            J_p[row + 1 : row + 4] = (Jw.T @ (R * s_a + skew(w) @ (R * s_z))).T
            for k in range(3):
                J_p[row + 4 + k] = g * (Jv0[mpt[k]][2] - v4)
        return ModelTerms(known=known, J_p=J_p, J_u=self._eye, J_w=self._eye)


def _cross(a: Array, b: Array) -> Array:
    """Row-wise a × b of (k, 3) arrays (np.cross costs more on small stacks)."""
    return np.stack(
        (a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2], a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]),
        axis=1,
    )
