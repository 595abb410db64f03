"""Wrist kinematic models between frames W1 and W2 (Table 2.2, eq. 2.11-2.16, 3.1-3.16).

Every model maps the two main wrist angles ``rho = [rho_wfe, rho_rud]`` (rad) to the rotation
Ω_wrist (W2 in W1 axes) and the internal translation d_wrist (m, W1 axes):

``"frtw"``        first-RUD-then-WFE, Ω = Ω_z(ρ_RUD) Ω_x(ρ_WFE)              (eq. 2.12)
``"fwtr"``        first-WFE-then-RUD, Ω = Ω_x(ρ_WFE) Ω_z(ρ_RUD)              (eq. 2.11)
``"wrwr"``        WFE-RUD-WFE-RUD, Ω = (Ω_x(ρ_WFE/2) Ω_z(ρ_RUD/2))²          (eq. 3.5)
``"ellipsoidal"`` Ω = Ω_z(ρ_RUD) Ω_y(β) Ω_x(ρ_WFE) with β from the basic quaternion
                  constraint ξ_y = 0 (eq. 3.1-3.2) and d_wrist from the ellipsoid contact
                  conditions (eq. 3.7-3.9, closed form A.1-A.3)
``"identified"``  the WKI regression form (eq. 3.14-3.16): Ω = Ω_z(ρ_RUD) Ω_y(β) Ω_x(ρ_WFE)
                  with β solving r_λ,wrist,est = 0, d_wrist = D_lin ρ + D_FLC z_FLC(ρ)

The sequential models have d_wrist = 0. For the ellipsoidal model the ball centre at rest is
placed at the joint centre, i.e. d_wrist(ρ) is reported relative to its rest value
[0, c_2, 0], so that the published frame offsets (l11, l12) keep their meaning.

Everything the simulator needs is exact: local angular and linear Jacobians with respect to
ρ and the velocity-product ("bias") terms, computed by :func:`wrist_local` (numba). The
``numpy`` helpers below wrap it for ordinary use.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = [
    "WRIST_KINDS",
    "WristLocal",
    "WristModel",
    "constraint_c_xi",
    "ellipsoid_d",
    "ellipsoid_d_closed_form",
    "ellipsoid_d_numeric",
    "flc_size",
    "flc_vector",
    "wrist_local",
]

Array = NDArray[np.float64]

WRIST_KINDS = ("frtw", "fwtr", "wrwr", "ellipsoidal", "identified")
_KIND_ID = {k: i for i, k in enumerate(WRIST_KINDS)}

# Constraint coefficient c of r = r0 + c·sin(ρW/2)sin(ρR/2) that makes each sequential model
# exact in its own generating angles (eq. 3.3, 3.4, 3.6); see DESIGN.md §5.
constraint_c_xi = {"frtw": 1.0, "fwtr": -1.0, "wrwr": -0.5, "ellipsoidal": 0.0}

# Packed parameter layout (float64 vector read by the numba kernel):
# [kind, flc_order, c_xi, c1, c2, c3, c_flc(m), D_lin(3x2 row-major), D_flc(3xm row-major)]
_P_KIND, _P_ORDER, _P_CXI, _P_RADII = 0, 1, 2, 3
_P_HEAD = 6


def flc_size(order: int) -> int:
    """Length (2n+1)² − 1 of the 2-D FLC vector z_wrist,FLC of order n (eq. 3.12)."""
    return (2 * order + 1) ** 2 - 1


@dataclass(frozen=True)
class WristModel:
    """A wrist model with its parameters, validated once.

    kind:      one of :data:`WRIST_KINDS`
    radii_m:   ellipsoid radii c_wrist,d (m), eq. 3.7; default from eq. 3.34
    c_xi:      rotation-constraint coefficient of the identified model (eq. 3.16)
    flc_order: FLC order n of the identified model (eq. 3.12-3.13)
    c_flc:     ((2n+1)²−1,) rotation FLC amplitudes c_wrist,Ω,FLC
    d_linear:  (3, 2) D_wrist,d,linear (m/rad)
    d_flc:     (3, (2n+1)²−1) D_wrist,d,FLC (m)
    """

    kind: str = "frtw"
    radii_m: tuple[float, float, float] = (0.03, 0.02, 0.025)
    c_xi: float = 1.0
    flc_order: int = 2
    c_flc: tuple[float, ...] = ()
    d_linear: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    d_flc: tuple[tuple[float, ...], ...] = ()
    packed: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in _KIND_ID:
            raise ConfigError(f"must be one of {', '.join(WRIST_KINDS)}; got {self.kind!r}", field="wrist_model")
        if len(self.radii_m) != 3 or min(self.radii_m) <= 0.0 or not np.all(np.isfinite(self.radii_m)):
            raise ConfigError("ellipsoid radii must be three positive lengths in metres", field="radii_m")
        if not 0 <= self.flc_order <= 6:
            raise ConfigError("FLC order must be between 0 and 6", field="flc_order")
        m = flc_size(self.flc_order)
        c_flc = np.zeros(m) if len(self.c_flc) == 0 else np.asarray(self.c_flc, dtype=float)
        d_flc = np.zeros((3, m)) if len(self.d_flc) == 0 else np.asarray(self.d_flc, dtype=float)
        d_lin = np.asarray(self.d_linear, dtype=float)
        if c_flc.shape != (m,):
            raise ConfigError(f"must have {m} entries for order {self.flc_order}", field="c_flc")
        if d_flc.shape != (3, m):
            raise ConfigError(f"must be 3 x {m} for order {self.flc_order}", field="d_flc")
        if d_lin.shape != (3, 2):
            raise ConfigError("must be 3 x 2", field="d_linear")
        c_xi = constraint_c_xi.get(self.kind, self.c_xi)
        packed = np.concatenate(
            [
                [float(_KIND_ID[self.kind]), float(self.flc_order), c_xi],
                np.asarray(self.radii_m, dtype=float),
                c_flc,
                d_lin.ravel(),
                d_flc.ravel(),
            ]
        )
        packed.setflags(write=False)
        object.__setattr__(self, "packed", packed)

    def local(self, rho: Array, rho_dot: Array | None = None) -> WristLocal:
        """Local kinematics at ``rho`` (2,) and ``rho_dot`` (2,) (default zero)."""
        out = WristLocal.empty()
        rd = np.zeros(2) if rho_dot is None else np.asarray(rho_dot, dtype=float)
        ok = wrist_local(self.packed, np.asarray(rho, dtype=float), rd, out.R, out.quat, out.Jw, out.aw, out.d, out.Jd, out.ad)
        out.ok = bool(ok)
        return out

    def rotation(self, rho: Array) -> Array:
        """Ω_wrist(ρ), (3, 3)."""
        return self.local(rho).R

    def translation(self, rho: Array) -> Array:
        """d_wrist(ρ), (3,) metres in W1 axes."""
        return self.local(rho).d


@dataclass
class WristLocal:
    """Output of :func:`wrist_local`; all in W1 axes.

    R (3,3) rotation, quat (4,) [w,x,y,z], Jw (3,2) angular velocity Jacobian ω = Jw ρ̇,
    aw (3,) angular acceleration at ρ̈ = 0, d (3,) translation, Jd (3,2), ad (3,).
    """

    R: Array
    quat: Array
    Jw: Array
    aw: Array
    d: Array
    Jd: Array
    ad: Array
    ok: bool = True

    @classmethod
    def empty(cls) -> WristLocal:
        return cls(np.eye(3), np.zeros(4), np.zeros((3, 2)), np.zeros(3), np.zeros(3), np.zeros((3, 2)), np.zeros(3))


# ----------------------------------------------------------------------------- numba kernels


@nb.njit(cache=True)
def _axis_rot(axis: int, a: float, out: Array) -> None:
    c = np.cos(a)
    s = np.sin(a)
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.0
    if axis == 0:
        out[0, 0] = 1.0
        out[1, 1] = c
        out[1, 2] = -s
        out[2, 1] = s
        out[2, 2] = c
    elif axis == 1:
        out[1, 1] = 1.0
        out[0, 0] = c
        out[0, 2] = s
        out[2, 0] = -s
        out[2, 2] = c
    else:
        out[2, 2] = 1.0
        out[0, 0] = c
        out[0, 1] = -s
        out[1, 0] = s
        out[1, 1] = c


@nb.njit(cache=True)
def _quat_mul_axis(q: Array, axis: int, a: float) -> None:
    """q <- q ⊗ q_axis(a) in place."""
    c = np.cos(0.5 * a)
    s = np.sin(0.5 * a)
    w, x, y, z = q[0], q[1], q[2], q[3]
    if axis == 0:
        q[0] = w * c - x * s
        q[1] = x * c + w * s
        q[2] = y * c + z * s
        q[3] = z * c - y * s
    elif axis == 1:
        q[0] = w * c - y * s
        q[1] = x * c - z * s
        q[2] = y * c + w * s
        q[3] = z * c + x * s
    else:
        q[0] = w * c - z * s
        q[1] = x * c + y * s
        q[2] = y * c - x * s
        q[3] = z * c + w * s


@nb.njit(cache=True)
def _flc_terms(order: int, a: float, c: float, z: Array, za: Array, zc: Array, zaa: Array, zac: Array, zcc: Array) -> None:
    """2-D FLC vector z(ρ) of eq. 3.12-3.13 and its first and second derivatives.

    a = ρ_WFE, c = ρ_RUD. vec() is column-major: entry j·(2n+1)+i = col_RUD[i]·row_WFE[j],
    with col = [1, sin(kρ)…, cos(kρ)…]; the leading 1 is dropped.
    """
    k = 2 * order + 1
    colR = np.empty(k)
    colR1 = np.empty(k)
    colR2 = np.empty(k)
    rowW = np.empty(k)
    rowW1 = np.empty(k)
    rowW2 = np.empty(k)
    colR[0] = 1.0
    colR1[0] = 0.0
    colR2[0] = 0.0
    rowW[0] = 1.0
    rowW1[0] = 0.0
    rowW2[0] = 0.0
    for h in range(1, order + 1):
        sc, cc = np.sin(h * c), np.cos(h * c)
        sa, ca = np.sin(h * a), np.cos(h * a)
        colR[h], colR1[h], colR2[h] = sc, h * cc, -h * h * sc
        colR[order + h], colR1[order + h], colR2[order + h] = cc, -h * sc, -h * h * cc
        rowW[h], rowW1[h], rowW2[h] = sa, h * ca, -h * h * sa
        rowW[order + h], rowW1[order + h], rowW2[order + h] = ca, -h * sa, -h * h * ca
    for j in range(k):
        for i in range(k):
            idx = j * k + i - 1
            if idx < 0:
                continue
            z[idx] = colR[i] * rowW[j]
            za[idx] = colR[i] * rowW1[j]
            zc[idx] = colR1[i] * rowW[j]
            zaa[idx] = colR[i] * rowW2[j]
            zac[idx] = colR1[i] * rowW1[j]
            zcc[idx] = colR2[i] * rowW[j]


@nb.njit(cache=True)
def _flc_arrays(order: int, a: float, c: float, m: int) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(z, z_a, z_c, z_aa, z_ac, z_cc), each (m,), of :func:`_flc_terms`; zeros when m = 0."""
    z = np.zeros(m)
    za = np.zeros(m)
    zc = np.zeros(m)
    zaa = np.zeros(m)
    zac = np.zeros(m)
    zcc = np.zeros(m)
    if m > 0:
        _flc_terms(order, a, c, z, za, zc, zaa, zac, zcc)
    return z, za, zc, zaa, zac, zcc


@nb.njit(cache=True)
def _cross(a: Array, b: Array, out: Array) -> None:
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    out[0] = x
    out[1] = y
    out[2] = z


@nb.njit(cache=True)
def _mv(M: Array, v: Array) -> Array:
    """Small dense matrix-vector product without BLAS."""
    out = np.zeros(M.shape[0])
    for i in range(M.shape[0]):
        acc = 0.0
        for j in range(M.shape[1]):
            acc += M[i, j] * v[j]
        out[i] = acc
    return out


@nb.njit(cache=True)
def wrist_local(
    params: Array, rho: Array, rhod: Array, R: Array, quat: Array, Jw: Array, aw: Array, d: Array, Jd: Array, ad: Array
) -> bool:
    """Local wrist kinematics W1 -> W2 (numba). Returns False if the model is infeasible at ρ.

    params: packed :class:`WristModel` parameters; rho, rhod: (2,) [ρ_WFE, ρ_RUD] and rates.
    Outputs (all W1 axes): R (3,3), quat (4,), Jw (3,2), aw (3,) = ω̇ at ρ̈ = 0,
    d (3,), Jd (3,2), ad (3,) = d̈ at ρ̈ = 0.
    """
    kind = int(params[_P_KIND])
    order = int(params[_P_ORDER])
    cxi = params[_P_CXI]
    a = rho[0]
    c = rho[1]
    ad_ = rhod[0]
    cd_ = rhod[1]
    m = (2 * order + 1) ** 2 - 1
    # FLC vector and derivatives (eq. 3.12-3.13), shared by rotation and translation
    z, za, zc, zaa, zac, zcc = _flc_arrays(order, a, c, m if kind == 4 else 0)
    # elementary rotation sequence: axes, angles, gradients (2,), biases ρ̇ᵀHρ̇
    n_el = 0
    axes = np.empty(4, dtype=np.int64)
    ang = np.empty(4)
    grad = np.zeros((4, 2))
    hb = np.zeros(4)
    ok = True
    if kind == 0:  # frtw: Rz(ρR) Rx(ρW)
        n_el = 2
        axes[0], ang[0], grad[0, 1] = 2, c, 1.0
        axes[1], ang[1], grad[1, 0] = 0, a, 1.0
    elif kind == 1:  # fwtr: Rx(ρW) Rz(ρR)
        n_el = 2
        axes[0], ang[0], grad[0, 0] = 0, a, 1.0
        axes[1], ang[1], grad[1, 1] = 2, c, 1.0
    elif kind == 2:  # wrwr: (Rx(ρW/2) Rz(ρR/2))²
        n_el = 4
        for k in range(2):
            axes[2 * k], ang[2 * k], grad[2 * k, 0] = 0, 0.5 * a, 0.5
            axes[2 * k + 1], ang[2 * k + 1], grad[2 * k + 1, 1] = 2, 0.5 * c, 0.5
    else:  # constrained z-y-x: Rz(ρR) Ry(β) Rx(ρW), β from ξ_y = c_ξ S_a S_c + c_FLCᵀ z
        n_el = 3
        Sa, Ca = np.sin(0.5 * a), np.cos(0.5 * a)
        Sc, Cc = np.sin(0.5 * c), np.cos(0.5 * c)
        K = cxi * Sa * Sc
        Ka = 0.5 * cxi * Ca * Sc
        Kc = 0.5 * cxi * Sa * Cc
        Kaa = -0.25 * cxi * Sa * Sc
        Kcc = -0.25 * cxi * Sa * Sc
        Kac = 0.25 * cxi * Ca * Cc
        if kind == 4 and m > 0:
            off = _P_HEAD
            for i in range(m):
                cf = params[off + i]
                K += cf * z[i]
                Ka += cf * za[i]
                Kc += cf * zc[i]
                Kaa += cf * zaa[i]
                Kac += cf * zac[i]
                Kcc += cf * zcc[i]
        A = Cc * Ca
        B = Sc * Sa
        Rn = np.sqrt(A * A + B * B)
        arg = K / Rn
        if arg > 1.0:
            arg = 1.0
            ok = False
        elif arg < -1.0:
            arg = -1.0
            ok = False
        half_b = np.arcsin(arg) - np.arctan2(B, A)
        beta = 2.0 * half_b
        Sb, Cb = np.sin(half_b), np.cos(half_b)
        # F(b; a, c) = A sin(b/2) + B cos(b/2) - K = 0, implicit derivatives of β(a, c)
        Aa, Ba = -0.5 * Cc * Sa, 0.5 * Sc * Ca
        Ac, Bc = -0.5 * Sc * Ca, 0.5 * Cc * Sa
        Fb = 0.5 * (A * Cb - B * Sb)
        Fbb = -0.25 * (A * Sb + B * Cb)
        Fa = Aa * Sb + Ba * Cb - Ka
        Fc = Ac * Sb + Bc * Cb - Kc
        Faa = -0.25 * (A * Sb + B * Cb) - Kaa
        Fcc = -0.25 * (A * Sb + B * Cb) - Kcc
        Fac = 0.25 * (B * Sb + A * Cb) - Kac
        Fab = 0.5 * (Aa * Cb - Ba * Sb)
        Fcb = 0.5 * (Ac * Cb - Bc * Sb)
        if abs(Fb) < 1e-12:
            ok = False
            Fb = 1e-12
        ba = -Fa / Fb
        bc = -Fc / Fb
        baa = -(Faa + 2.0 * Fab * ba + Fbb * ba * ba) / Fb
        bcc = -(Fcc + 2.0 * Fcb * bc + Fbb * bc * bc) / Fb
        bac = -(Fac + Fab * bc + Fcb * ba + Fbb * ba * bc) / Fb
        axes[0], ang[0], grad[0, 1] = 2, c, 1.0
        axes[1], ang[1] = 1, beta
        grad[1, 0], grad[1, 1] = ba, bc
        hb[1] = baa * ad_ * ad_ + 2.0 * bac * ad_ * cd_ + bcc * cd_ * cd_
        axes[2], ang[2], grad[2, 0] = 0, a, 1.0

    # ---- rotation chain: R = Π R_axis(θ_k); ω = Σ z_k θ̇_k; ω̇_bias = Σ (ω_<k × z_k) θ̇_k + z_k h_k
    Rp = np.eye(3)
    Rk = np.empty((3, 3))
    tmp = np.empty((3, 3))
    wp = np.zeros(3)
    zk = np.empty(3)
    cr = np.empty(3)
    quat[0] = 1.0
    quat[1] = 0.0
    quat[2] = 0.0
    quat[3] = 0.0
    for i in range(3):
        aw[i] = 0.0
        for j in range(2):
            Jw[i, j] = 0.0
    for k in range(n_el):
        ax = axes[k]
        for i in range(3):
            zk[i] = Rp[i, ax]
        thd = grad[k, 0] * ad_ + grad[k, 1] * cd_
        _cross(wp, zk, cr)
        for i in range(3):
            Jw[i, 0] += zk[i] * grad[k, 0]
            Jw[i, 1] += zk[i] * grad[k, 1]
            aw[i] += cr[i] * thd + zk[i] * hb[k]
            wp[i] += zk[i] * thd
        _axis_rot(ax, ang[k], Rk)
        for i in range(3):
            for j in range(3):
                s = 0.0
                for h in range(3):
                    s += Rp[i, h] * Rk[h, j]
                tmp[i, j] = s
        Rp[:, :] = tmp
        _quat_mul_axis(quat, ax, ang[k])
    R[:, :] = Rp

    # ---- translation
    for i in range(3):
        d[i] = 0.0
        ad[i] = 0.0
        Jd[i, 0] = 0.0
        Jd[i, 1] = 0.0
    if kind == 3:
        # d = P e_y / sqrt(P_yy) - [0, c2, 0], P = Ω C² Ωᵀ  (eq. 3.7-3.9, see module docstring)
        r1, r2, r3 = params[_P_RADII], params[_P_RADII + 1], params[_P_RADII + 2]
        C2 = np.array([r1 * r1, r2 * r2, r3 * r3])
        P = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                s = 0.0
                for h in range(3):
                    s += R[i, h] * C2[h] * R[j, h]
                P[i, j] = s
        ey = np.array([0.0, 1.0, 0.0])
        av = P[:, 1].copy()
        sq = np.sqrt(av[1])
        for i in range(3):
            d[i] = av[i] / sq
        d[1] -= r2
        t1 = np.empty(3)
        t2 = np.empty(3)
        col = np.empty(3)
        for j in range(2):
            for i in range(3):
                col[i] = Jw[i, j]
            _cross(col, av, t1)
            _cross(col, ey, t2)
            adot = t1 - _mv(P, t2)
            sdot = adot[1] / (2.0 * sq)
            for i in range(3):
                Jd[i, j] = adot[i] / sq - av[i] * sdot / (sq * sq)
        # velocity-product term
        om = _mv(Jw, rhod)
        u = np.empty(3)
        _cross(om, ey, u)
        _cross(om, av, t1)
        adot = t1 - _mv(P, u)  # Ṗ e_y
        # P̈ e_y = α×P_y − P(α×e_y) + ω×(Ṗ e_y) − Ṗ(ω×e_y),  Ṗ v = ω×(P v) − P(ω×v)
        _cross(aw, av, t1)
        _cross(aw, ey, t2)
        addot = t1 - _mv(P, t2)
        _cross(om, adot, t1)
        addot += t1
        Pu = _mv(P, u)
        _cross(om, Pu, t1)
        _cross(om, u, t2)
        addot -= t1 - _mv(P, t2)
        sdot = adot[1] / (2.0 * sq)
        sddot = addot[1] / (2.0 * sq) - sdot * sdot / sq
        for i in range(3):
            ad[i] = (
                addot[i] / sq
                - 2.0 * adot[i] * sdot / (sq * sq)
                - av[i] * sddot / (sq * sq)
                + 2.0 * av[i] * sdot * sdot / (sq * sq * sq)
            )
    elif kind == 4:
        off_lin = _P_HEAD + m
        off_flc = off_lin + 6
        for i in range(3):
            d[i] = params[off_lin + 2 * i] * a + params[off_lin + 2 * i + 1] * c
            Jd[i, 0] = params[off_lin + 2 * i]
            Jd[i, 1] = params[off_lin + 2 * i + 1]
        if m > 0:
            for i in range(3):
                for h in range(m):
                    D = params[off_flc + i * m + h]
                    d[i] += D * z[h]
                    Jd[i, 0] += D * za[h]
                    Jd[i, 1] += D * zc[h]
                    ad[i] += D * (zaa[h] * ad_ * ad_ + 2.0 * zac[h] * ad_ * cd_ + zcc[h] * cd_ * cd_)
    return ok


# ----------------------------------------------------------------------------- numpy helpers


def flc_vector(rho: Array, order: int = 2) -> Array:
    """z_wrist,FLC(ρ) of eq. 3.12-3.13, shape ((2n+1)²−1,)."""
    m = flc_size(order)
    out = [np.empty(m) for _ in range(6)]
    _flc_terms(order, float(rho[0]), float(rho[1]), *out)
    return out[0]


def ellipsoid_d(R: Array, radii_m: tuple[float, float, float]) -> Array:
    """d_wrist of the ellipsoidal joint (eq. 3.7-3.9), not rest-subtracted: d = P e_y / √P_yy
    with P = Ω C² Ωᵀ. R: (3, 3) or (n, 3, 3) -> (3,) or (n, 3)."""
    C2 = np.asarray(radii_m, dtype=float) ** 2
    Rm = np.asarray(R, dtype=float)
    a = np.einsum("...ij,j,...j->...i", Rm, C2, Rm[..., 1, :])  # P e_y = Ω C² (Ωᵀ e_y)
    return np.asarray(a / np.sqrt(a[..., 1:2]), dtype=np.float64)


def ellipsoid_d_closed_form(R: Array, radii_m: tuple[float, float, float]) -> Array:
    """d_wrist of the ellipsoidal joint by the text's closed form (eq. A.1-A.3).

    R: Ω_wrist (3, 3); radii (m). Uses the y-x-z Euler angles of eq. A.3:
    Ω = Ω_y(zy) Ω_x(zx) Ω_z(zz). Returned in W1 axes, not rest-subtracted.
    """
    c1, c2, c3 = (r * r for r in radii_m)
    # Ω_y(b)Ω_x(a)Ω_z(g): R[1,2] = -sin(a); R[0,2] = cos(a)sin(b); R[2,2] = cos(a)cos(b);
    # R[1,0] = cos(a)sin(g); R[1,1] = cos(a)cos(g)
    zx = np.arcsin(np.clip(-R[1, 2], -1.0, 1.0))
    zy = np.arctan2(R[0, 2], R[2, 2])
    zz = np.arctan2(R[1, 0], R[1, 1])
    sx, cx = np.sin(zx), np.cos(zx)
    sy, cy = np.sin(zy), np.cos(zy)
    sz, cz = np.sin(zz), np.cos(zz)
    # As printed, eq. A.2a/A.2c put c_3² in front of the bracket; the algebra (and the numeric
    # solve of eq. 3.7 + 3.9) needs it on the first term inside: cos(x)·(c_3² sin x sin y − …).
    z1 = -(cx * (c3 * sx * sy - c1 * sx * sy + (c1 - c2) * sx * sy * cz**2 + (c2 - c1) * cy * sz * cz))
    z2 = np.sqrt(c3 * sx**2 - c1 * sz**2 * sx**2 + c1 * sz**2 + c2 * sz**2 * sx**2 - c2 * sz**2 - c2 * sx**2 + c2)
    z3 = -(cx * (c3 * cy * sx - c1 * cy * sx + (c1 - c2) * cy * sx * cz**2 + (c1 - c2) * sz * sy * cz))
    z4 = np.sqrt(-c3 * cx**2 + c3 - c1 * cz**2 * cx**2 + c1 * cx**2 + c2 * cz**2 * cx**2)
    return np.array([z1 / z4, z2, z3 / z4])


def ellipsoid_d_numeric(R: Array, radii_m: tuple[float, float, float], guess: Array | None = None) -> Array:
    """d_wrist of the ellipsoidal joint by solving eq. 3.7 and 3.9 numerically (reference form)."""
    from scipy.optimize import fsolve

    Cinv2 = np.diag([1.0 / r**2 for r in radii_m])

    def residual(dv: Array) -> Array:
        u = R.T @ dv
        r37 = u @ Cinv2 @ u - 1.0
        normal = 2.0 * Cinv2 @ u
        r39 = (R @ normal)[[0, 2]]
        return np.array([r37, r39[0], r39[1]])

    x0 = np.array([0.0, radii_m[1], 0.0]) if guess is None else guess
    sol, _info, _ier, msg = fsolve(residual, x0, full_output=True, xtol=1e-13)
    if np.max(np.abs(residual(sol))) > 1e-10:
        raise RuntimeError(f"ellipsoid solve failed: {msg}")
    return np.asarray(sol)
