"""The controller's model of TAWE in the wrist outputs y = ρ (eq. 2.45, 4.6) with the hand as
the uncertain body (eq. 4.13; sheet §B, "what the controller treats as unknown").

Known part: forearm-hand-exo kinematics (true or identified, any :class:`WristModel`), the
exoskeleton links, damping; the hand's mass and inertia are *not* known. The uncertain body sits
at the hand CAD frame (``arm_imu2_adjust``) with mass m and a full inertia tensor
[Ixx, Ixy, Ixz, Iyy, Iyz, Izz] (frame axes), and a load tetrahedron (circumradius 0.2 m, sheet
§B) around that frame whose vertex masses m_v1..3 and m_v4 = m − Σ carry its weight: 10
parameters [m, I (6), m_v1, m_v2, m_v3] (the published θ₁).

With q̇ = Λ ρ̇ on the closed chain (eq. 2.23) and J̇ by central differences along q̇:

    known = M_ct ζ̇ + C_ct ζ + g_ct  of the known bodies                       (eq. 2.43)
    J_pᵀ p = Λᵀ [ m J_dᵀ a_d + J_ωᵀ (I_w a_ω + ω × I_w J_ω Λ ζ) ] + Λᵀ Σ_k m_k g J_d,k,z
    a_d = J_d Λ ζ̇ + (J̇_d Λ + J_d Λ̇) ζ,  a_ω likewise                         (eq. B.4-B.5)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from tawe_engine.control.controllers import ModelTerms
from tawe_engine.control.tawe_model_kernel import terms_kernel, update_kernel
from tawe_engine.dynamics.arm4d import tetrahedron_vertices
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.errors import ClosureError
from tawe_engine.kinematics.tawe_chain import ACTUATED_Q, EXO_Q, N_Q, WRIST_Q
from tawe_engine.kinematics.tree import TreeData, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

__all__ = ["N_HAND_PARAMS", "TaweControlModel"]

Array = NDArray[np.float64]
N_HAND_PARAMS = 10
R_TETRA = 0.1632993161855452
_UNIT_I = [((0, 0),), ((0, 1), (1, 0)), ((0, 2), (2, 0)), ((1, 1),), ((1, 2), (2, 1)), ((2, 2),)]


class TaweControlModel:
    """ControlModel for TAWE in y = ρ (n_q = 2) with the hand unknown; call :meth:`update` with
    the measured (ρ, ρ̇) each cycle. ``j_w_scale`` sets J_w,y = j_w_scale · J_u,exo,y (the
    published J_ww = 0.5 Bᵀ)."""

    n_q = 2
    n_p = N_HAND_PARAMS

    def __init__(
        self,
        params: TaweParams | None = None,
        wrist: WristModel | None = None,
        *,
        j_w_scale: float = 0.5,
        eps: float = 1e-6,
        fast: bool = True,
    ) -> None:
        p = params or TaweParams()
        self.params_known = p.with_hand(mass=0.0)
        self.model = ControlTargetingModel(self.params_known, wrist or WristModel("frtw"), fd_eps=eps)
        self.tree = self.model.tree
        self.i_hand = self.tree.index["arm_imu2_adjust"]
        self.g = p.g
        self.verts = tetrahedron_vertices(R_TETRA)
        self.j_w_scale = j_w_scale
        self.eps = eps
        self.fast = fast
        self._d = [TreeData(self.tree) for _ in range(3)]
        self._terms = self.model.evaluate(np.zeros(2))
        # fast form: preallocated state of the numba kernels (tawe_model_kernel)
        T = self._terms
        self._q, self._qd = T.q.copy(), T.qd.copy()
        self._L, self._Ld = T.Lambda.copy(), T.Lambda_dot.copy()
        self._M, self._C, self._g_ct, self._J_u = T.M_ct.copy(), T.C_ct.copy(), T.g_ct.copy(), T.J_u_exo.copy()
        cm = self.model
        self._bodies = (
            np.array([b[0] for b in cm._bodies], dtype=np.int64),
            np.array([b[1] for b in cm._bodies]),
            np.array([b[2] for b in cm._bodies]),
            np.array([b[3] for b in cm._bodies]),
        )
        self._idx = (
            cm.closure.iA,
            cm.closure.iE,
            np.array(EXO_Q, dtype=np.int64),
            np.array(WRIST_Q, dtype=np.int64),
            np.array(ACTUATED_Q, dtype=np.int64),
        )
        self._tree_arrays = self.tree.arrays()
        self._darr = tuple(d.arrays() for d in self._d)
        self._known = np.zeros(2)
        self._J_p = np.zeros((N_HAND_PARAMS, 2))
        self._rho = np.zeros(2)
        self._rho_dot = np.zeros(2)
        self.update(np.zeros(2), np.zeros(2))

    @property
    def J_u(self) -> Array:
        """J_u,exo,y (2, 2) at the last update (rows: servo joints 1, 2)."""
        return self._J_u if self.fast else self._terms.J_u_exo

    def update(self, rho: Array, rho_dot: Array) -> None:
        if not self.fast:
            self._update_reference(rho, rho_dot)
            return
        self._rho[:] = rho
        self._rho_dot[:] = rho_dot
        code = self._run_kernel()
        if code != 0:  # a large jump: close the chain by continuation (reference path), retry
            res = self.model.closure.solve(self._rho, guess=None)
            self._q[:] = res.q
            code = self._run_kernel()
            if code != 0:
                raise ClosureError(
                    "the control model cannot close the chain", state={"rho_wfe": float(rho[0]), "rho_rud": float(rho[1])}
                )

    def _run_kernel(self) -> int:
        iA, iE, dep, ind, act = self._idx
        b = self._bodies
        d0, dp, dm = self._darr
        return int(
            update_kernel(
                self._tree_arrays, self._rho, self._rho_dot, self._q, self._qd, iA, iE, dep, ind, act,
                b[0], b[1], b[2], b[3], self.model._b, self.eps, self.model.closure.tol, self.model.closure.max_iter,
                d0, dp, dm, self._L, self._Ld, self._M, self._C, self._g_ct, self._J_u,
            )
        )  # fmt: skip

    def _update_reference(self, rho: Array, rho_dot: Array) -> None:
        T = self.model.evaluate(np.asarray(rho, float), np.asarray(rho_dot, float))
        self._terms = T
        q, qd, e = T.q, T.qd, self.eps
        for d, qq, vv in ((self._d[0], q, qd), (self._d[1], q + e * qd, np.zeros(N_Q)), (self._d[2], q - e * qd, np.zeros(N_Q))):
            tree_kinematics(*self.tree.arrays(), qq, vv, *d.arrays())

    def _point_jv(self, d: TreeData, v: Array) -> Array:
        """J_d (3, n) of a point fixed at v (frame axes) in the hand frame."""
        i = self.i_hand
        r = d.R[i] @ v
        S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        return np.asarray(d.Jv[i] - S @ d.Jw[i])

    def terms(self, t: float, zeta: Array, zeta_dot: Array) -> ModelTerms:
        if not self.fast:
            return self._terms_reference(zeta, zeta_dot)
        d0, dp, dm = self._darr
        terms_kernel(
            np.asarray(zeta, dtype=np.float64), np.asarray(zeta_dot, dtype=np.float64), self.i_hand, self.g, self.verts,
            self.eps, d0, dp, dm, self._qd, self._L, self._Ld, self._M, self._C, self._g_ct, self._known, self._J_p,
        )  # fmt: skip
        return ModelTerms(known=self._known, J_p=self._J_p, J_u=self._J_u, J_w=self.j_w_scale * self._J_u)

    def _terms_reference(self, zeta: Array, zeta_dot: Array) -> ModelTerms:
        T = self._terms
        L, Ld = T.Lambda, T.Lambda_dot
        known = T.M_ct @ zeta_dot + T.C_ct @ zeta + T.g_ct
        d0, dp, dm = self._d
        i, e = self.i_hand, self.eps
        Jv, Jw, R, w = d0.Jv[i], d0.Jw[i], d0.R[i], d0.w[i]
        Jvd = (dp.Jv[i] - dm.Jv[i]) / (2 * e)
        Jwd = (dp.Jw[i] - dm.Jw[i]) / (2 * e)
        qz, qzd = L @ zeta, L @ zeta_dot
        a_v = Jv @ qzd + Jvd @ qz + Jv @ (Ld @ zeta)
        a_w = Jw @ qzd + Jwd @ qz + Jw @ (Ld @ zeta)
        Jwz = Jw @ qz
        J_p = np.zeros((N_HAND_PARAMS, 2))
        jv4 = self._point_jv(d0, self.verts[3])[2]
        J_p[0] = L.T @ (Jv.T @ a_v + self.g * jv4)
        for k, entries in enumerate(_UNIT_I):
            E = np.zeros((3, 3))
            for a, b in entries:
                E[a, b] = 1.0
            Iw = R @ E @ R.T
            J_p[1 + k] = L.T @ (Jw.T @ (Iw @ a_w + np.cross(w, Iw @ Jwz)))
        for k in range(3):
            J_p[7 + k] = L.T @ (self.g * (self._point_jv(d0, self.verts[k])[2] - jv4))
        J_u = T.J_u_exo
        return ModelTerms(known=known, J_p=J_p, J_u=J_u, J_w=self.j_w_scale * J_u)


def _true_hand_params(p: TaweParams) -> Array:
    """The hand as [m, I (about the hand frame origin), m_v1..3] when its COM is at the frame
    origin (lm13 = 0): equal vertex masses put the tetrahedron's centroid there."""
    hand = next(b for b in p.bodies if b.name == "hand")
    return np.array([hand.mass, *hand.inertia, hand.mass / 4, hand.mass / 4, hand.mass / 4])


def hand_at_frame_origin(p: TaweParams | None = None) -> TaweParams:
    """Parameters with the hand COM moved onto its frame origin (for exact-structure checks)."""
    return replace(p or TaweParams(), lm13=(0.0, 0.0, 0.0))
