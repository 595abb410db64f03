"""The end-attachment constraint of the closed chain (eq. 2.19) as a numba kernel."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = ["attachment_constraint"]

Array = NDArray[np.float64]


@nb.njit(cache=True)
def attachment_constraint(
    quat: Array, p: Array, w: Array, Jw: Array, Jv: Array, aw: Array, av: Array, iA: int, iE: int,
    psi: Array, J: Array, Jb: Array,
) -> None:  # fmt: skip
    """Rigid attachment of frame iE to frame iA (eq. 2.19): ψ (6,), J = ∂ψ/∂q (6,n), Jb = J̇ q̇.

    ψ = [p_A − p_E; vec(ξ_A ⊗ ξ*_E)]. With ξ_rel = (w, v):
    d/dt vec = ½(wI − [v]×) ω_A − ½(wI + [v]×) ω_E,  ẇ = −½ v·(ω_A − ω_E).
    """
    nq = J.shape[1]
    aw_, ax, ay, az = quat[iA, 0], quat[iA, 1], quat[iA, 2], quat[iA, 3]
    ew, ex, ey, ez = quat[iE, 0], -quat[iE, 1], -quat[iE, 2], -quat[iE, 3]
    rw = aw_ * ew - ax * ex - ay * ey - az * ez
    rx = aw_ * ex + ax * ew + ay * ez - az * ey
    ry = aw_ * ey - ax * ez + ay * ew + az * ex
    rz = aw_ * ez + ax * ey - ay * ex + az * ew
    if rw < 0.0:  # same rotation, keep the branch near the identity
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    for a in range(3):
        psi[a] = p[iA, a] - p[iE, a]
        Jb[a] = av[iA, a] - av[iE, a]
        for b in range(nq):
            J[a, b] = Jv[iA, a, b] - Jv[iE, a, b]
    psi[3] = rx
    psi[4] = ry
    psi[5] = rz
    # L− = ½(wI − [v]×), L+ = ½(wI + [v]×)
    Lm = np.empty((3, 3))
    Lp = np.empty((3, 3))
    Lm[0, 0] = Lp[0, 0] = 0.5 * rw
    Lm[1, 1] = Lp[1, 1] = 0.5 * rw
    Lm[2, 2] = Lp[2, 2] = 0.5 * rw
    Lm[0, 1], Lp[0, 1] = 0.5 * rz, -0.5 * rz
    Lm[0, 2], Lp[0, 2] = -0.5 * ry, 0.5 * ry
    Lm[1, 0], Lp[1, 0] = -0.5 * rz, 0.5 * rz
    Lm[1, 2], Lp[1, 2] = 0.5 * rx, -0.5 * rx
    Lm[2, 0], Lp[2, 0] = 0.5 * ry, -0.5 * ry
    Lm[2, 1], Lp[2, 1] = -0.5 * rx, 0.5 * rx
    for a in range(3):
        for b in range(nq):
            s = 0.0
            for c in range(3):
                s += Lm[a, c] * Jw[iA, c, b] - Lp[a, c] * Jw[iE, c, b]
            J[3 + a, b] = s
    # rates of the relative quaternion
    dw0 = w[iA, 0] - w[iE, 0]
    dw1 = w[iA, 1] - w[iE, 1]
    dw2 = w[iA, 2] - w[iE, 2]
    rwd = -0.5 * (rx * dw0 + ry * dw1 + rz * dw2)
    vd = np.empty(3)
    for a in range(3):
        s = 0.0
        for c in range(3):
            s += Lm[a, c] * w[iA, c] - Lp[a, c] * w[iE, c]
        vd[a] = s
    # bias: ½(ẇI − [v̇]×) ω_A − ½(ẇI + [v̇]×) ω_E + L− α_A − L+ α_E  (α at q̈ = 0)
    wa0, wa1, wa2 = w[iA, 0], w[iA, 1], w[iA, 2]
    we0, we1, we2 = w[iE, 0], w[iE, 1], w[iE, 2]
    # [v̇]× ω = v̇ × ω
    cA0 = vd[1] * wa2 - vd[2] * wa1
    cA1 = vd[2] * wa0 - vd[0] * wa2
    cA2 = vd[0] * wa1 - vd[1] * wa0
    cE0 = vd[1] * we2 - vd[2] * we1
    cE1 = vd[2] * we0 - vd[0] * we2
    cE2 = vd[0] * we1 - vd[1] * we0
    Jb[3] = 0.5 * (rwd * wa0 - cA0) - 0.5 * (rwd * we0 + cE0)
    Jb[4] = 0.5 * (rwd * wa1 - cA1) - 0.5 * (rwd * we1 + cE1)
    Jb[5] = 0.5 * (rwd * wa2 - cA2) - 0.5 * (rwd * we2 + cE2)
    for a in range(3):
        s = 0.0
        for c in range(3):
            s += Lm[a, c] * aw[iA, c] - Lp[a, c] * aw[iE, c]
        Jb[3 + a] += s
