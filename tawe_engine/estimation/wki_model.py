"""The WKI regression model (eq. 3.12-3.17, 3.27-3.28, 3.32) with exact Jacobians (numba).

State layout (``WKILayout``), n = 119 for the full model with FLC order 2::

    x = [ξ_a,1 (4) | c_ξ | c_FLC (m) | d_a,1 (3) | d_a,2 (3) | vec D_lin (6) | vec D_FLC (3m) | κ (3) | x_κ,int (3)]

with m = (2n+1)² − 1 = 24, vec column-major (eq. 3.17). The wrist rotation is carried as its
z-y-x Euler angles κ = [κ_x, κ_y, κ_z] (ρ_WFE = κ_x, ρ_RUD = κ_z), which gives the text's
count: 113 kinematic parameters + 3 + 3 = 119 states. The simplified model (Fig. 3.6) drops
c_FLC, D_lin and D_FLC: 11 parameters, 17 states.

Process (eq. 3.32c): parameters constant; κ⁺ = κ(ξ*_a,1 ⊗ (ξ_a,end + w_ξ)) (eq. 2.3, 3.11);
x_int⁺ = x_int + c_int κ⁺. Observation (eq. 3.32d-e), all with target 0:

    h = [ r_λ,wrist,est (eq. 3.16) ; d_a,end,est − d_a,end (eq. 3.15, 3) ; ‖ξ_a,1‖ − 1 ; x_int (3) ; f_sp (eq. 3.27) ]

Ω(ξ_a,1) uses eq. 2.2c as written (exact for unit ξ; the norm pseudo-observation keeps ξ
unit), the quaternion-to-Euler map normalizes its argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.kinematics.wrist import _flc_arrays, flc_size

__all__ = ["WKILayout", "kappa_of_quat", "quat_matrix_and_derivs", "rot_zyx_and_derivs", "wki_observe", "wki_predict_kappa"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class WKILayout:
    """Index layout of the WKI state for a model ("full" or "simplified") and FLC order."""

    full: bool
    order: int

    @property
    def m(self) -> int:
        return flc_size(self.order) if self.full else 0

    @property
    def n_dlin(self) -> int:
        return 6 if self.full else 0

    @property
    def i_cxi(self) -> int:
        return 4

    @property
    def i_cflc(self) -> int:
        return 5

    @property
    def i_da1(self) -> int:
        return 5 + self.m

    @property
    def i_da2(self) -> int:
        return self.i_da1 + 3

    @property
    def i_dlin(self) -> int:
        return self.i_da2 + 3

    @property
    def i_dflc(self) -> int:
        return self.i_dlin + self.n_dlin

    @property
    def n_params(self) -> int:
        return self.i_dflc + 3 * self.m

    @property
    def i_kappa(self) -> int:
        return self.n_params

    @property
    def i_int(self) -> int:
        return self.n_params + 3

    @property
    def n(self) -> int:
        return self.n_params + 6

    def sparse_indices(self) -> NDArray[np.int64]:
        """Indices of p_wrist,sp = [c_FLC, vec D_lin, vec D_FLC] (eq. 3.32)."""
        idx = list(range(self.i_cflc, self.i_cflc + self.m)) + list(range(self.i_dlin, self.i_dflc + 3 * self.m))
        return np.asarray(idx, dtype=np.int64)

    def length_mask(self) -> NDArray[np.bool_]:
        """True for states measured in metres (d_a,1, d_a,2, D_lin, D_FLC)."""
        mask = np.zeros(self.n, dtype=bool)
        mask[self.i_da1 : self.i_dflc + 3 * self.m] = True
        return mask

    def ints(self) -> NDArray[np.int64]:
        """[order, m, i_cflc, i_da1, i_da2, i_dlin, n_dlin, i_dflc, i_kappa, i_int] for the kernels."""
        return np.array(
            [
                self.order if self.full else 0,
                self.m,
                self.i_cflc,
                self.i_da1,
                self.i_da2,
                self.i_dlin,
                self.n_dlin,
                self.i_dflc,
                self.i_kappa,
                self.i_int,
            ],
            dtype=np.int64,
        )


@nb.njit(cache=True)
def kappa_of_quat(q: Array, kappa: Array, J: Array) -> None:
    """z-y-x Euler angles of q/‖q‖ (eq. 2.3) and their Jacobian J = ∂κ/∂q (3, 4)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    N = w * w + x * x + y * y + z * z
    # κx = atan2(a, b)
    a = 2.0 * (w * x + y * z)
    b = w * w - x * x - y * y + z * z
    d = a * a + b * b
    kappa[0] = np.arctan2(a, b)
    da = (2.0 * x, 2.0 * w, 2.0 * z, 2.0 * y)
    db = (2.0 * w, -2.0 * x, -2.0 * y, 2.0 * z)
    for k in range(4):
        J[0, k] = (b * da[k] - a * db[k]) / d
    # κy = asin(s/N)
    s = 2.0 * (w * y - x * z)
    arg = s / N
    if arg > 1.0:
        arg = 1.0
    elif arg < -1.0:
        arg = -1.0
    kappa[1] = np.arcsin(arg)
    ds = (2.0 * y, -2.0 * z, 2.0 * w, -2.0 * x)
    dN = (2.0 * w, 2.0 * x, 2.0 * y, 2.0 * z)
    c = np.sqrt(max(1.0 - arg * arg, 1e-24))
    for k in range(4):
        J[1, k] = (ds[k] / N - s * dN[k] / (N * N)) / c
    # κz = atan2(a, b)
    a = 2.0 * (w * z + x * y)
    b = w * w + x * x - y * y - z * z
    d = a * a + b * b
    kappa[2] = np.arctan2(a, b)
    da = (2.0 * z, 2.0 * y, 2.0 * x, 2.0 * w)
    db = (2.0 * w, 2.0 * x, -2.0 * y, -2.0 * z)
    for k in range(4):
        J[2, k] = (b * da[k] - a * db[k]) / d


@nb.njit(cache=True)
def wki_predict_kappa(xi_a1: Array, xi_end: Array, kappa: Array, G_a1: Array, G_end: Array) -> None:
    """κ = κ(ξ*_a,1 ⊗ ξ_a,end) (eq. 3.11, 2.3) with ∂κ/∂ξ_a,1 and ∂κ/∂ξ_a,end, each (3, 4)."""
    aw, ax, ay, az = xi_a1[0], -xi_a1[1], -xi_a1[2], -xi_a1[3]  # conjugate
    ew, ex, ey, ez = xi_end[0], xi_end[1], xi_end[2], xi_end[3]
    qw = np.empty(4)
    qw[0] = aw * ew - ax * ex - ay * ey - az * ez
    qw[1] = aw * ex + ax * ew + ay * ez - az * ey
    qw[2] = aw * ey - ax * ez + ay * ew + az * ex
    qw[3] = aw * ez + ax * ey - ay * ex + az * ew
    Jq = np.empty((3, 4))
    kappa_of_quat(qw, kappa, Jq)
    # ∂(p ⊗ e)/∂p = M_R(e); p = conj(ξ_a1) -> times diag(1, -1, -1, -1)
    MR = np.array([[ew, -ex, -ey, -ez], [ex, ew, ez, -ey], [ey, -ez, ew, ex], [ez, ey, -ex, ew]])
    ML = np.array([[aw, -ax, -ay, -az], [ax, aw, -az, ay], [ay, az, aw, -ax], [az, -ay, ax, aw]])
    sgn = (1.0, -1.0, -1.0, -1.0)
    for i in range(3):
        for k in range(4):
            s1 = 0.0
            s2 = 0.0
            for j in range(4):
                s1 += Jq[i, j] * MR[j, k]
                s2 += Jq[i, j] * ML[j, k]
            G_a1[i, k] = s1 * sgn[k]
            G_end[i, k] = s2


@nb.njit(cache=True)
def quat_matrix_and_derivs(q: Array, R: Array, dR: Array) -> None:
    """Ω(q) of eq. 2.2c as written and ∂Ω/∂q_k (4, 3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (w * y + x * z)
    R[1, 0] = 2.0 * (w * z + x * y)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (w * x + y * z)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    # d/dw
    dR[0, 0, 0], dR[0, 0, 1], dR[0, 0, 2] = 0.0, -2.0 * z, 2.0 * y
    dR[0, 1, 0], dR[0, 1, 1], dR[0, 1, 2] = 2.0 * z, 0.0, -2.0 * x
    dR[0, 2, 0], dR[0, 2, 1], dR[0, 2, 2] = -2.0 * y, 2.0 * x, 0.0
    # d/dx
    dR[1, 0, 0], dR[1, 0, 1], dR[1, 0, 2] = 0.0, 2.0 * y, 2.0 * z
    dR[1, 1, 0], dR[1, 1, 1], dR[1, 1, 2] = 2.0 * y, -4.0 * x, -2.0 * w
    dR[1, 2, 0], dR[1, 2, 1], dR[1, 2, 2] = 2.0 * z, 2.0 * w, -4.0 * x
    # d/dy
    dR[2, 0, 0], dR[2, 0, 1], dR[2, 0, 2] = -4.0 * y, 2.0 * x, 2.0 * w
    dR[2, 1, 0], dR[2, 1, 1], dR[2, 1, 2] = 2.0 * x, 0.0, 2.0 * z
    dR[2, 2, 0], dR[2, 2, 1], dR[2, 2, 2] = -2.0 * w, 2.0 * z, -4.0 * y
    # d/dz
    dR[3, 0, 0], dR[3, 0, 1], dR[3, 0, 2] = -4.0 * z, -2.0 * w, 2.0 * x
    dR[3, 1, 0], dR[3, 1, 1], dR[3, 1, 2] = 2.0 * w, -4.0 * z, 2.0 * y
    dR[3, 2, 0], dR[3, 2, 1], dR[3, 2, 2] = 2.0 * x, 2.0 * y, 0.0


@nb.njit(cache=True)
def rot_zyx_and_derivs(k: Array, R: Array, dR: Array) -> None:
    """Ω(κ) = Ω_z(κz) Ω_y(κy) Ω_x(κx) (eq. 2.4) and ∂Ω/∂κ_j (3, 3, 3), j = x, y, z."""
    cx, sx = np.cos(k[0]), np.sin(k[0])
    cy, sy = np.cos(k[1]), np.sin(k[1])
    cz, sz = np.cos(k[2]), np.sin(k[2])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    dRx = np.array([[0.0, 0.0, 0.0], [0.0, -sx, -cx], [0.0, cx, -sx]])
    dRy = np.array([[-sy, 0.0, cy], [0.0, 0.0, 0.0], [-cy, 0.0, -sy]])
    dRz = np.array([[-sz, -cz, 0.0], [cz, -sz, 0.0], [0.0, 0.0, 0.0]])
    Rzy = Rz @ Ry
    R[:, :] = Rzy @ Rx
    dR[0] = Rzy @ dRx
    dR[1] = Rz @ dRy @ Rx
    dR[2] = dRz @ Ry @ Rx


@nb.njit(cache=True)
def wki_observe(
    x: Array, d_end: Array, lay: Array, sp_idx: Array, sp_a: Array, sp_b: Array, c_sp: float, c_sp0: float, use_sp: bool,
    h: Array, H: Array,
) -> None:  # fmt: skip
    """Pseudo-observations h (8 or 9,) and their Jacobian H (·, n) at state x (eq. 3.32d-e)."""
    order, m, i_cflc, i_da1, i_da2, i_dlin, n_dlin, i_dflc, i_k, i_int = (
        lay[0], lay[1], lay[2], lay[3], lay[4], lay[5], lay[6], lay[7], lay[8], lay[9],
    )  # fmt: skip
    n = x.shape[0]
    for r in range(H.shape[0]):
        h[r] = 0.0
        for c in range(n):
            H[r, c] = 0.0
    kx, ky, kz = x[i_k], x[i_k + 1], x[i_k + 2]
    z, za, zc, _, _, _ = _flc_arrays(order, kx, kz, m)
    # ---- rotation constraint r = −ξ_y(κ) + c_ξ sin(κx/2) sin(κz/2) + c_FLCᵀ z   (eq. 3.16)
    Cx, Sx = np.cos(0.5 * kx), np.sin(0.5 * kx)
    Cy, Sy = np.cos(0.5 * ky), np.sin(0.5 * ky)
    Cz, Sz = np.cos(0.5 * kz), np.sin(0.5 * kz)
    xi_y = Cz * Sy * Cx + Sz * Cy * Sx
    cxi = x[4]
    r = -xi_y + cxi * Sx * Sz
    drx = -0.5 * (-Cz * Sy * Sx + Sz * Cy * Cx) + cxi * 0.5 * Cx * Sz
    dry = -0.5 * (Cz * Cy * Cx - Sz * Sy * Sx)
    drz = -0.5 * (-Sz * Sy * Cx + Cz * Cy * Sx) + cxi * 0.5 * Sx * Cz
    for i in range(m):
        cf = x[i_cflc + i]
        r += cf * z[i]
        drx += cf * za[i]
        drz += cf * zc[i]
        H[0, i_cflc + i] = z[i]
    h[0] = r
    H[0, 4] = Sx * Sz
    H[0, i_k] = drx
    H[0, i_k + 1] = dry
    H[0, i_k + 2] = drz
    # ---- translation e = d_a1 + Ωq (d_w + Ωκ d_a2) − d_end   (eq. 3.14-3.15)
    Rq = np.empty((3, 3))
    dRq = np.empty((4, 3, 3))
    quat_matrix_and_derivs(x[0:4], Rq, dRq)
    Rk = np.empty((3, 3))
    dRk = np.empty((3, 3, 3))
    rot_zyx_and_derivs(x[i_k : i_k + 3], Rk, dRk)
    da2 = x[i_da2 : i_da2 + 3]
    dw = np.zeros(3)
    dw_a = np.zeros(3)  # ∂d_w/∂κx
    dw_c = np.zeros(3)  # ∂d_w/∂κz
    if n_dlin > 0:
        for i in range(3):
            Dl0 = x[i_dlin + i]  # column 0 (WFE), column-major vec
            Dl1 = x[i_dlin + 3 + i]  # column 1 (RUD)
            dw[i] += Dl0 * kx + Dl1 * kz
            dw_a[i] += Dl0
            dw_c[i] += Dl1
    for hh in range(m):
        for i in range(3):
            D = x[i_dflc + 3 * hh + i]
            dw[i] += D * z[hh]
            dw_a[i] += D * za[hh]
            dw_c[i] += D * zc[hh]
    v = np.empty(3)  # d_w + Ωκ d_a2
    for i in range(3):
        v[i] = dw[i] + Rk[i, 0] * da2[0] + Rk[i, 1] * da2[1] + Rk[i, 2] * da2[2]
    RqRk = Rq @ Rk
    for i in range(3):
        e = x[i_da1 + i] - d_end[i]
        for j in range(3):
            e += Rq[i, j] * v[j]
        h[1 + i] = e
        H[1 + i, i_da1 + i] = 1.0
        for j in range(3):
            H[1 + i, i_da2 + j] = RqRk[i, j]
        for k in range(4):
            s = 0.0
            for j in range(3):
                s += dRq[k, i, j] * v[j]
            H[1 + i, k] = s
        # κ columns: Ωq (∂d_w/∂κ_j + ∂Ωκ/∂κ_j d_a2)
        for jk in range(3):
            s = 0.0
            for j in range(3):
                t = dRk[jk, j, 0] * da2[0] + dRk[jk, j, 1] * da2[1] + dRk[jk, j, 2] * da2[2]
                if jk == 0:
                    t += dw_a[j]
                elif jk == 2:
                    t += dw_c[j]
                s += Rq[i, j] * t
            H[1 + i, i_k + jk] = s
        if n_dlin > 0:
            for j in range(3):
                H[1 + i, i_dlin + j] = Rq[i, j] * kx
                H[1 + i, i_dlin + 3 + j] = Rq[i, j] * kz
        for hh in range(m):
            for j in range(3):
                H[1 + i, i_dflc + 3 * hh + j] = Rq[i, j] * z[hh]
    # ---- ‖ξ_a1‖ − 1 and the Euler integral (eq. 3.32d)
    nq = np.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2)
    h[4] = nq - 1.0
    for k in range(4):
        H[4, k] = x[k] / nq
    for j in range(3):
        h[5 + j] = x[i_int + j]
        H[5 + j, i_int + j] = 1.0
    # ---- sparsity-promoting scalar f_sp (eq. 3.27-3.28)
    if use_sp:
        acc = 0.0
        for t in range(sp_idx.shape[0]):
            dd = sp_a[t] * (x[sp_idx[t]] - sp_b[t])
            acc += np.sqrt(dd * dd + c_sp * c_sp) - c_sp
        f = np.sqrt(acc + c_sp0) - np.sqrt(c_sp0)
        h[8] = f
        den = 2.0 * (f + np.sqrt(c_sp0))
        for t in range(sp_idx.shape[0]):
            dev = x[sp_idx[t]] - sp_b[t]
            dd = sp_a[t] * dev
            H[8, sp_idx[t]] = sp_a[t] * sp_a[t] * dev / np.sqrt(dd * dd + c_sp * c_sp) / den
