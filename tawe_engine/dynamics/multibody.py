"""Multibody dynamics on a frame tree: Kane's method (eq. B.4-B.6) and constrained motion
with Lagrange multipliers (eq. B.7-B.9), as numba kernels.

For bodies j at frames i (centre of mass at the frame origin, inertia Φ_j in frame axes):

    M = Σ m_j J_d,iᵀ J_d,i + J_ω,iᵀ (Ω_i Φ_j Ω_iᵀ) J_ω,i                      (eq. B.4-B.5)
    h = C q̇ = Σ m_j J_d,iᵀ (J̇_d,i q̇) + J_ω,iᵀ (I_w (J̇_ω,i q̇) + ω_i × I_w ω_i)
    Q_g = Σ J_d,iᵀ m_j (g_j − a_base)

The constrained equations of motion (eq. B.7-B.9, with ψ the holonomic constraint, J = ∂ψ/∂q)

    [ M  Jᵀ ] [ q̈ ]   [ Q − h                       ]
    [ J  0  ] [ μ ] = [ −J̇q̇ − 2ω_b ψ̇ − ω_b² ψ       ]

use critically damped Baumgarte stabilization at ω_b (rad/s), solved by a Schur complement
on the Cholesky factor of M. (The published code used c(ψ + ψ̇) with c = 100, whose slow pole
is at −1 s⁻¹; we place both poles at −ω_b; see docs/dynamics.md.)
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "chol_factor",
    "chol_solve",
    "chol_solve_rows",
    "constrained_accel",
    "mass_bias_gravity",
]

Array = NDArray[np.float64]


@nb.njit(cache=True)
def mass_bias_gravity(
    R: Array, w: Array, Jw: Array, Jv: Array, aw: Array, av: Array,
    bframe: Array, bmass: Array, binertia: Array, bgacc: Array, a_base: Array,
    M: Array, h: Array, Qg: Array,
) -> None:  # fmt: skip
    """Fill M (n,n), h = C q̇ (n,), and the gravity/base-excitation force Q_g (n,)."""
    nq = M.shape[0]
    for a in range(nq):
        h[a] = 0.0
        Qg[a] = 0.0
        for b in range(nq):
            M[a, b] = 0.0
    Iw = np.empty((3, 3))
    IJ = np.empty((3, nq))
    tmp = np.empty((3, 3))
    Iwv = np.empty(3)
    Iaw = np.empty(3)
    f = np.empty(3)
    for j in range(bframe.shape[0]):
        i = bframe[j]
        m = bmass[j]
        # I_w = Ω Φ Ωᵀ
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += R[i, a, c] * binertia[j, c, b]
                tmp[a, b] = s
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += tmp[a, c] * R[i, b, c]
                Iw[a, b] = s
        for a in range(3):
            for b in range(nq):
                IJ[a, b] = Iw[a, 0] * Jw[i, 0, b] + Iw[a, 1] * Jw[i, 1, b] + Iw[a, 2] * Jw[i, 2, b]
        for a in range(nq):
            for b in range(a, nq):
                s = m * (Jv[i, 0, a] * Jv[i, 0, b] + Jv[i, 1, a] * Jv[i, 1, b] + Jv[i, 2, a] * Jv[i, 2, b])
                s += Jw[i, 0, a] * IJ[0, b] + Jw[i, 1, a] * IJ[1, b] + Jw[i, 2, a] * IJ[2, b]
                M[a, b] += s
        for a in range(3):
            Iwv[a] = Iw[a, 0] * w[i, 0] + Iw[a, 1] * w[i, 1] + Iw[a, 2] * w[i, 2]
            Iaw[a] = Iw[a, 0] * aw[i, 0] + Iw[a, 1] * aw[i, 1] + Iw[a, 2] * aw[i, 2]
        # τ_bias = I_w α_b + ω × I_w ω
        t0 = Iaw[0] + w[i, 1] * Iwv[2] - w[i, 2] * Iwv[1]
        t1 = Iaw[1] + w[i, 2] * Iwv[0] - w[i, 0] * Iwv[2]
        t2 = Iaw[2] + w[i, 0] * Iwv[1] - w[i, 1] * Iwv[0]
        f[0] = -m * a_base[0]
        f[1] = -m * a_base[1]
        f[2] = -m * (bgacc[j] + a_base[2])
        for a in range(nq):
            h[a] += m * (Jv[i, 0, a] * av[i, 0] + Jv[i, 1, a] * av[i, 1] + Jv[i, 2, a] * av[i, 2])
            h[a] += Jw[i, 0, a] * t0 + Jw[i, 1, a] * t1 + Jw[i, 2, a] * t2
            Qg[a] += Jv[i, 0, a] * f[0] + Jv[i, 1, a] * f[1] + Jv[i, 2, a] * f[2]
    for a in range(nq):
        for b in range(a):
            M[a, b] = M[b, a]


@nb.njit(cache=True)
def chol_factor(A: Array, L: Array) -> bool:
    """Lower Cholesky factor L of a symmetric positive definite A; False if not SPD."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@nb.njit(cache=True)
def chol_solve(L: Array, b: Array, x: Array) -> None:
    """Solve L Lᵀ x = b (x may alias b)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@nb.njit(cache=True)
def chol_solve_rows(L: Array, B: Array, X: Array) -> None:
    """X[r, :] = (L Lᵀ)⁻¹ B[r, :] for every row r (X may alias B)."""
    col = np.empty(L.shape[0])
    for r in range(B.shape[0]):
        for i in range(L.shape[0]):
            col[i] = B[r, i]
        chol_solve(L, col, col)
        for i in range(L.shape[0]):
            X[r, i] = col[i]


@nb.njit(cache=True)
def constrained_accel(M: Array, rhs: Array, J: Array, gamma: Array, qdd: Array, lam: Array) -> bool:
    """Solve M q̈ + Jᵀ λ = rhs, J q̈ = γ for q̈ (n,) and λ (m,) (eq. B.9). False if singular."""
    n = M.shape[0]
    m = J.shape[0]
    L = np.empty((n, n))
    if not chol_factor(M, L):
        return False
    x = np.empty(n)
    chol_solve(L, rhs, x)  # x = M⁻¹ rhs
    if m == 0:
        for i in range(n):
            qdd[i] = x[i]
        return True
    Yt = np.empty((m, n))  # (M⁻¹ Jᵀ)ᵀ
    chol_solve_rows(L, J, Yt)
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            s = 0.0
            for i in range(n):
                s += J[a, i] * Yt[b, i]
            S[a, b] = s
    Ls = np.empty((m, m))
    if not chol_factor(S, Ls):
        return False
    r = np.empty(m)
    for a in range(m):
        s = -gamma[a]
        for i in range(n):
            s += J[a, i] * x[i]
        r[a] = s
    chol_solve(Ls, r, lam)
    for i in range(n):
        s = x[i]
        for j in range(m):
            s -= Yt[j, i] * lam[j]
        qdd[i] = s
    return True
