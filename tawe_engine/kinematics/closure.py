"""Chain closure: exoskeleton joint angles, rates and accelerations from the wrist state
(eq. 2.21-2.24).

Given ρ = [ρ_WFE, ρ_RUD] (and rates), solve r_λ,end(q_exo, ρ) = 0 (eq. 2.19) for the six exo
angles by damped Newton iterations, warm-started from the previous solution (or from a path
of intermediate wrist states when the jump is large). Then (eq. 2.23-2.24)

    q̇_dep = −J_dep⁻¹ J_indep ρ̇,   q̈_dep = −J_dep⁻¹ (J_indep ρ̈ + J̇ q̇)

with J = ∂r_λ,end/∂q split into the wrist (indep) and exo (dep) columns.
A wrist state outside the reachable set raises :class:`ClosureError` naming the state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ClosureError
from tawe_engine.kinematics.attachment import attachment_constraint
from tawe_engine.kinematics.tawe_chain import EXO_Q, N_Q, WRIST_Q
from tawe_engine.kinematics.tree import TreeData, TreeModel, tree_kinematics

__all__ = ["ChainClosure", "ClosureResult"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ClosureResult:
    """q (8,), qd (8,), qdd (8,) of the closed chain, the residual ‖ψ‖ and σ_min(J_dep)."""

    q: Array
    qd: Array
    qdd: Array
    residual: float
    sigma_min: float
    iterations: int


class ChainClosure:
    """Closes the forearm-TAWE chain for a :class:`TreeModel` built by ``build_tawe_tree``.

    tol: constraint residual tolerance (m and quaternion units); max_iter per solve.
    sigma_min_limit: smallest singular value of J_dep below which the pose is singular.
    """

    def __init__(self, tree: TreeModel, *, tol: float = 1e-11, max_iter: int = 30, sigma_min_limit: float = 1e-6):
        self.tree = tree
        self.data = TreeData(tree)
        self.iA = tree.index["arm_imu2"]
        self.iE = tree.index["exo_imu2"]
        self.tol = tol
        self.max_iter = max_iter
        self.sigma_min_limit = sigma_min_limit
        self._psi = np.zeros(6)
        self._J = np.zeros((6, N_Q))
        self._Jb = np.zeros(6)
        self._q = np.zeros(N_Q)
        self._last_exo = np.zeros(6)
        self._last_rho = np.zeros(2)
        self._dep = np.array(EXO_Q)
        self._ind = np.array(WRIST_Q)

    def evaluate(self, q: Array, qd: Array) -> tuple[Array, Array, Array]:
        """ψ (6,), J (6, 8) and J̇q̇ (6,) at (q, q̇); views valid until the next call."""
        d = self.data
        tree_kinematics(*self.tree.arrays(), q, qd, *d.arrays())
        attachment_constraint(d.quat, d.p, d.w, d.Jw, d.Jv, d.aw, d.av, self.iA, self.iE, self._psi, self._J, self._Jb)
        return self._psi, self._J, self._Jb

    def _newton(self, rho: Array, exo0: Array) -> tuple[Array, float, int]:
        q = self._q
        q[:] = 0.0
        q[0], q[1] = rho
        q[2:] = exo0
        zero = np.zeros(N_Q)
        res = np.inf
        for it in range(self.max_iter):
            psi, J, _ = self.evaluate(q, zero)
            res = float(np.max(np.abs(psi)))
            if res < self.tol:
                return q[2:].copy(), res, it
            Jd = J[:, self._dep]
            step = np.linalg.lstsq(Jd, -psi, rcond=None)[0]
            # limit the step to keep Newton in its basin
            n = np.max(np.abs(step))
            if n > 0.3:
                step *= 0.3 / n
            q[2:] += step
        return q[2:].copy(), res, self.max_iter

    def solve(
        self,
        rho: Array,
        rho_dot: Array | None = None,
        rho_ddot: Array | None = None,
        *,
        guess: Array | None = None,
    ) -> ClosureResult:
        """Close the chain at wrist state ρ (2,), with optional rates and accelerations."""
        rho = np.asarray(rho, dtype=float)
        rd = np.zeros(2) if rho_dot is None else np.asarray(rho_dot, dtype=float)
        rdd = np.zeros(2) if rho_ddot is None else np.asarray(rho_ddot, dtype=float)
        state = {"rho_wfe": float(rho[0]), "rho_rud": float(rho[1])}
        if not (np.all(np.isfinite(rho)) and np.all(np.isfinite(rd)) and np.all(np.isfinite(rdd))):
            raise ClosureError("wrist state is not finite", state=state)
        start = self._last_exo if guess is None else np.asarray(guess, dtype=float)
        start_rho = self._last_rho if guess is None else rho
        exo, res, it = start.copy(), np.inf, 0
        # continuation from the last solved wrist state in steps of ≤ 0.1 rad
        n_sub = max(1, int(np.ceil(np.max(np.abs(rho - start_rho)) / 0.1)))
        for k in range(1, n_sub + 1):
            r_k = start_rho + (rho - start_rho) * (k / n_sub)
            exo, res, it = self._newton(r_k, exo)
            if res > 1e-6:
                break
        if res > self.tol * 10:
            raise ClosureError("the exoskeleton cannot close the chain at this wrist state", state=state)
        q = np.zeros(N_Q)
        q[0:2] = rho
        q[2:] = exo
        _, J, _ = self.evaluate(q, np.zeros(N_Q))
        Jd = J[:, self._dep].copy()
        Ji = J[:, self._ind].copy()
        sv = np.linalg.svd(Jd, compute_uv=False)
        if sv[-1] < self.sigma_min_limit:
            raise ClosureError("the closed chain is singular at this wrist state", state=state)
        qd = np.zeros(N_Q)
        qd[0:2] = rd
        qd[2:] = -np.linalg.solve(Jd, Ji @ rd)  # eq. 2.23
        _, _, Jb = self.evaluate(q, qd)
        qdd = np.zeros(N_Q)
        qdd[0:2] = rdd
        qdd[2:] = -np.linalg.solve(Jd, Ji @ rdd + Jb)  # eq. 2.24
        self._last_exo = exo.copy()
        self._last_rho = rho.copy()
        return ClosureResult(q=q, qd=qd, qdd=qdd, residual=res, sigma_min=float(sv[-1]), iterations=it)
