"""Numba kernels of the TAWE control model (the fast form of
:class:`tawe_engine.control.tawe_model.TaweControlModel`; the numpy form in
:mod:`tawe_engine.dynamics.reduced` and ``TaweControlModel(fast=False)`` is the reference it is
tested against, step by step, in tests/tawe_engine/control/test_tawe_model.py).

:func:`update_kernel` closes the chain at ρ by Newton from the previous exo angles, then at
q, q ± ε q̇ evaluates (same formulas as the reference, eq. 2.23, 2.37, 2.43-2.44, B.4-B.5):

    Λ = [I₂; −J_dep⁻¹ J_indep] (8,2), Λ̇ by central difference, q̇ = Λ ρ̇
    M (8,8), C (8,8) with J̇ by central difference, Q_g (8,)
    M_ct = ΛᵀMΛ, C_ct = ΛᵀCΛ + ΛᵀMΛ̇, g_ct = −Λᵀ(Q_g − B q̇), J_u = Λ[servo rows]

and keeps the hand frame's Jacobians, rotation and rates for :func:`terms_kernel`, which
builds the known feed-forward and the hand regressor J_p (10, 2) for given ζ, ζ̇.
Status codes: 0 ok, 1 Newton did not converge, 2 J_dep singular.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.kinematics.attachment import attachment_constraint
from tawe_engine.kinematics.tree import tree_kinematics
from tawe_engine.linalg import solve_square

__all__ = ["terms_kernel", "update_kernel"]

Array = NDArray[np.float64]


@nb.njit(cache=True)
def _lambda(J: Array, dep: Array, ind: Array, A: Array, B: Array, LU: Array, X: Array, L: Array) -> bool:
    """Λ (n,2) from the constraint Jacobian J (6,n)."""
    for a in range(6):
        for b in range(6):
            A[a, b] = J[a, dep[b]]
        for b in range(2):
            B[a, b] = -J[a, ind[b]]
    if not solve_square(A, B, LU, X):
        return False
    for a in range(L.shape[0]):
        L[a, 0] = 0.0
        L[a, 1] = 0.0
    L[ind[0], 0] = 1.0
    L[ind[1], 1] = 1.0
    for a in range(6):
        L[dep[a], 0] = X[a, 0]
        L[dep[a], 1] = X[a, 1]
    return True


@nb.njit(cache=True)
def update_kernel(
    tree: tuple,  # type: ignore[type-arg]
    rho: Array, rho_dot: Array, q: Array, qd: Array,
    iA: int, iE: int, dep: Array, ind: Array, act: Array,
    bframe: Array, bmass: Array, binertia: Array, bgacc: Array, damping: Array,
    eps: float, tol: float, max_iter: int,
    d0: tuple, dp: tuple, dm: tuple,  # type: ignore[type-arg]
    L: Array, Ld: Array, M_ct: Array, C_ct: Array, g_ct: Array, J_u: Array,
) -> int:  # fmt: skip
    """Fill the model terms in place; q (n,) holds the previous solution on entry (warm start).
    d0/dp/dm are TreeData.arrays() tuples evaluated at q, q + εq̇, q − εq̇ (kept for terms_kernel)."""
    n = q.shape[0]
    psi = np.empty(6)
    J = np.empty((6, n))
    Jb = np.empty(6)
    A = np.empty((6, 6))
    B = np.empty((6, 2))
    LU = np.empty((6, 6))
    X = np.empty((6, 2))
    step = np.empty((6, 1))
    rhs = np.empty((6, 1))
    zero = np.zeros(n)
    q[ind[0]] = rho[0]
    q[ind[1]] = rho[1]
    # ---- Newton on the exo angles (eq. 2.19)
    converged = False
    for _ in range(max_iter):
        tree_kinematics(*tree, q, zero, *d0)
        attachment_constraint(d0[1], d0[2], d0[3], d0[5], d0[6], d0[7], d0[8], iA, iE, psi, J, Jb)
        res = 0.0
        for a in range(6):
            res = max(res, abs(psi[a]))
        if res < tol:
            converged = True
            break
        for a in range(6):
            rhs[a, 0] = -psi[a]
            for b in range(6):
                A[a, b] = J[a, dep[b]]
        if not solve_square(A, rhs, LU, step):
            return 2
        big = 0.0
        for a in range(6):
            big = max(big, abs(step[a, 0]))
        s = 0.3 / big if big > 0.3 else 1.0
        for a in range(6):
            q[dep[a]] += s * step[a, 0]
    if not converged:
        return 1
    # ---- Λ, q̇ at q (d0 holds the kinematics at q from the last Newton pass)
    if not _lambda(J, dep, ind, A, B, LU, X, L):
        return 2
    for a in range(n):
        qd[a] = L[a, 0] * rho_dot[0] + L[a, 1] * rho_dot[1]
    # ---- q ± ε q̇: Jacobians for J̇ and Λ̇
    Lp = np.empty((n, 2))
    Lm = np.empty((n, 2))
    qp = q + eps * qd
    qm = q - eps * qd
    tree_kinematics(*tree, qp, zero, *dp)
    attachment_constraint(dp[1], dp[2], dp[3], dp[5], dp[6], dp[7], dp[8], iA, iE, psi, J, Jb)
    if not _lambda(J, dep, ind, A, B, LU, X, Lp):
        return 2
    tree_kinematics(*tree, qm, zero, *dm)
    attachment_constraint(dm[1], dm[2], dm[3], dm[5], dm[6], dm[7], dm[8], iA, iE, psi, J, Jb)
    if not _lambda(J, dep, ind, A, B, LU, X, Lm):
        return 2
    for a in range(n):
        for b in range(2):
            Ld[a, b] = (Lp[a, b] - Lm[a, b]) / (2.0 * eps)
    # ---- M, C, Q_g (eq. B.4-B.5), same formulas as ControlTargetingModel.mass_coriolis_gravity
    R0, Jw0, Jv0 = d0[0], d0[5], d0[6]
    Jwp, Jvp, Jwm, Jvm = dp[5], dp[6], dm[5], dm[6]
    M = np.zeros((n, n))
    C = np.zeros((n, n))
    Qg = np.zeros(n)
    Iw = np.empty((3, 3))
    tmp = np.empty((3, 3))
    IJ = np.empty((3, n))
    Jvd = np.empty((3, n))
    Jwd = np.empty((3, n))
    om = np.empty(3)
    SIJ = np.empty((3, n))
    for j in range(bframe.shape[0]):
        i = bframe[j]
        m = bmass[j]
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += R0[i, a, c] * binertia[j, c, b]
                tmp[a, b] = s
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += tmp[a, c] * R0[i, b, c]
                Iw[a, b] = s
        for a in range(3):
            s = 0.0
            for b in range(n):
                Jvd[a, b] = (Jvp[i, a, b] - Jvm[i, a, b]) / (2.0 * eps)
                Jwd[a, b] = (Jwp[i, a, b] - Jwm[i, a, b]) / (2.0 * eps)
                s += Jw0[i, a, b] * qd[b]
            om[a] = s
        for a in range(3):
            for b in range(n):
                IJ[a, b] = Iw[a, 0] * Jw0[i, 0, b] + Iw[a, 1] * Jw0[i, 1, b] + Iw[a, 2] * Jw0[i, 2, b]
        for b in range(n):  # S(ω) I_w J_ω
            SIJ[0, b] = om[1] * IJ[2, b] - om[2] * IJ[1, b]
            SIJ[1, b] = om[2] * IJ[0, b] - om[0] * IJ[2, b]
            SIJ[2, b] = om[0] * IJ[1, b] - om[1] * IJ[0, b]
        for a in range(n):
            for b in range(n):
                mv = Jv0[i, 0, a] * Jv0[i, 0, b] + Jv0[i, 1, a] * Jv0[i, 1, b] + Jv0[i, 2, a] * Jv0[i, 2, b]
                mw = Jw0[i, 0, a] * IJ[0, b] + Jw0[i, 1, a] * IJ[1, b] + Jw0[i, 2, a] * IJ[2, b]
                M[a, b] += m * mv + mw
                cv = Jv0[i, 0, a] * Jvd[0, b] + Jv0[i, 1, a] * Jvd[1, b] + Jv0[i, 2, a] * Jvd[2, b]
                cw = IJ[0, a] * Jwd[0, b] + IJ[1, a] * Jwd[1, b] + IJ[2, a] * Jwd[2, b]
                cs = Jw0[i, 0, a] * SIJ[0, b] + Jw0[i, 1, a] * SIJ[1, b] + Jw0[i, 2, a] * SIJ[2, b]
                C[a, b] += m * cv + cw + cs
            Qg[a] += -m * bgacc[j] * Jv0[i, 2, a]
    # ---- reduced terms (eq. 2.37, 2.43a, 2.44)
    ML = M @ L
    MLd = M @ Ld
    CL = C @ L
    for a in range(2):
        s = 0.0
        for k in range(n):
            s -= L[k, a] * (Qg[k] - damping[k] * qd[k])
        g_ct[a] = s
        for b in range(2):
            sm = 0.0
            sc = 0.0
            for k in range(n):
                sm += L[k, a] * ML[k, b]
                sc += L[k, a] * (CL[k, b] + MLd[k, b])
            M_ct[a, b] = sm
            C_ct[a, b] = sc
    M_ct[0, 1] = M_ct[1, 0] = 0.5 * (M_ct[0, 1] + M_ct[1, 0])
    for a in range(act.shape[0]):
        J_u[a, 0] = L[act[a], 0]
        J_u[a, 1] = L[act[a], 1]
    return 0


@nb.njit(cache=True)
def _point_z_row(Jv: Array, Jw: Array, R: Array, i: int, v: Array, out: Array) -> None:
    """Row z of the Jacobian of a point fixed at v (frame axes) in frame i: J_v − [R v]× J_ω."""
    r0 = R[i, 0, 0] * v[0] + R[i, 0, 1] * v[1] + R[i, 0, 2] * v[2]
    r1 = R[i, 1, 0] * v[0] + R[i, 1, 1] * v[1] + R[i, 1, 2] * v[2]
    for b in range(Jv.shape[2]):
        # ([r]× J_ω) row 2 = r0 Jω_y − r1 Jω_x
        out[b] = Jv[i, 2, b] - (r0 * Jw[i, 1, b] - r1 * Jw[i, 0, b])


@nb.njit(cache=True)
def terms_kernel(
    zeta: Array, zeta_dot: Array, i: int, g: float, verts: Array, eps: float,
    d0: tuple, dp: tuple, dm: tuple, qd: Array,  # type: ignore[type-arg]
    L: Array, Ld: Array, M_ct: Array, C_ct: Array, g_ct: Array,
    known: Array, J_p: Array,
) -> None:  # fmt: skip
    """known (2,) = M_ct ζ̇ + C_ct ζ + g_ct and the hand regressor J_p (10, 2) (see tawe_model)."""
    n = L.shape[0]
    R, Jw, Jv = d0[0], d0[5], d0[6]
    for a in range(2):
        known[a] = M_ct[a, 0] * zeta_dot[0] + M_ct[a, 1] * zeta_dot[1] + C_ct[a, 0] * zeta[0] + C_ct[a, 1] * zeta[1] + g_ct[a]
    qz = np.empty(n)
    qzd = np.empty(n)
    ldz = np.empty(n)
    for k in range(n):
        qz[k] = L[k, 0] * zeta[0] + L[k, 1] * zeta[1]
        qzd[k] = L[k, 0] * zeta_dot[0] + L[k, 1] * zeta_dot[1]
        ldz[k] = Ld[k, 0] * zeta[0] + Ld[k, 1] * zeta[1]
    av = np.zeros(3)
    aw = np.zeros(3)
    wz = np.zeros(3)
    om = np.zeros(3)
    for a in range(3):
        for k in range(n):
            jvd = (dp[6][i, a, k] - dm[6][i, a, k]) / (2.0 * eps)
            jwd = (dp[5][i, a, k] - dm[5][i, a, k]) / (2.0 * eps)
            av[a] += Jv[i, a, k] * (qzd[k] + ldz[k]) + jvd * qz[k]
            aw[a] += Jw[i, a, k] * (qzd[k] + ldz[k]) + jwd * qz[k]
            wz[a] += Jw[i, a, k] * qz[k]
            om[a] += Jw[i, a, k] * qd[k]
    f = np.empty(n)
    row4 = np.empty(n)
    row = np.empty(n)
    _point_z_row(Jv, Jw, R, i, verts[3], row4)
    # mass row: Λᵀ (J_vᵀ a_v + g J_v,4,z)
    for k in range(n):
        f[k] = Jv[i, 0, k] * av[0] + Jv[i, 1, k] * av[1] + Jv[i, 2, k] * av[2] + g * row4[k]
    for c in range(2):
        J_p[0, c] = 0.0
        for k in range(n):
            J_p[0, c] += L[k, c] * f[k]
    # inertia rows: unit tensors E in frame axes, I_w = R E Rᵀ
    E = np.zeros((3, 3))
    Iw = np.empty((3, 3))
    t1 = np.empty(3)
    t2 = np.empty(3)
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for r in range(6):
        a0, b0 = pairs[r]
        for a in range(3):
            for b in range(3):
                E[a, b] = 0.0
        E[a0, b0] = 1.0
        E[b0, a0] = 1.0
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    for e in range(3):
                        s += R[i, a, c] * E[c, e] * R[i, b, e]
                Iw[a, b] = s
        for a in range(3):
            t1[a] = Iw[a, 0] * aw[0] + Iw[a, 1] * aw[1] + Iw[a, 2] * aw[2]
            t2[a] = Iw[a, 0] * wz[0] + Iw[a, 1] * wz[1] + Iw[a, 2] * wz[2]
        x0 = t1[0] + om[1] * t2[2] - om[2] * t2[1]
        x1 = t1[1] + om[2] * t2[0] - om[0] * t2[2]
        x2 = t1[2] + om[0] * t2[1] - om[1] * t2[0]
        for k in range(n):
            f[k] = Jw[i, 0, k] * x0 + Jw[i, 1, k] * x1 + Jw[i, 2, k] * x2
        for c in range(2):
            s = 0.0
            for k in range(n):
                s += L[k, c] * f[k]
            J_p[1 + r, c] = s
    # vertex rows: Λᵀ g (J_v,k,z − J_v,4,z)
    for v in range(3):
        _point_z_row(Jv, Jw, R, i, verts[v], row)
        for c in range(2):
            s = 0.0
            for k in range(n):
                s += L[k, c] * g * (row[k] - row4[k])
            J_p[7 + v, c] = s
