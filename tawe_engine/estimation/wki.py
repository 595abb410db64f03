"""Real-time wrist kinematics identification: the (sparsity-promoting) EKF of ch. 3.

    wki = WristKinematicsIdentifier(WKIConfig())        # full model, SP-EKF
    est = wki.step(xi_a_end, d_a_end)                   # (4,) [w,x,y,z], (3,) m
    est.rho                                             # (2,) [rho_wfe, rho_rud] rad

Filter (eq. 3.18-3.24, the zero-target pseudo-measurement form of sheet §D.4):

    x̂ = f(x̄, u);  P̂ = F P Fᵀ + F_w Q_ξ F_wᵀ + Q_p                      (eq. 3.21a-b)
    ŷ = h(x̂, u);  S = H P̂ Hᵀ + R                                     (eq. 3.21c)
    K = P̂ Hᵀ S⁻¹;  x̄ = x̂ − K ŷ  (target y = 0);  P = P̂ − K S Kᵀ        (eq. 3.22)

with the model of :mod:`tawe_engine.estimation.wki_model` (exact Jacobians). The fast form
exploits F's structure (identity on the 113 parameters; only the 6 κ/x_int rows depend on
ξ_a,1) and updates P in place, O(n²·m_y); :class:`WKIReference` is the plain dense form built
on filterpy, and the tests check the two agree step by step.

Covariances (eq. 3.37-3.39) are the text's values as printed, read in SI (lengths in metres):
R_WKI,d = 10⁻⁶ m² is a 1 mm standard deviation on the measured translation, the size of the
noise of sec. 3.3.3. docs/wki.md compares this reading with a centimetre one (every length
variance × 10⁻⁴): with centimetres the full model does not converge from the text's zero start.

Robustness: a non-finite input, or a quaternion whose norm deviates from 1 by more than
``quat_norm_tolerance`` (default 0.05), is rejected (``ok = False``) and leaves x and P
untouched; smaller deviations are normalized. A step whose innovation covariance is not
positive definite, or that would make x or P non-finite, is also rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.dynamics.multibody import chol_factor, chol_solve_rows
from tawe_engine.errors import ConfigError
from tawe_engine.estimation.wki_model import WKILayout, wki_observe, wki_predict_kappa
from tawe_engine.schema import check_fields, param

__all__ = ["STATUS", "WKIConfig", "WKIEstimate", "WKIReference", "WristKinematicsIdentifier"]

Array = NDArray[np.float64]

STATUS = {
    0: "ok",
    1: "non-finite input",
    2: "input quaternion not unit",
    3: "innovation covariance not SPD",
    4: "non-finite update",
}


@dataclass(frozen=True)
class WKIConfig:
    """Configuration of the identifier; covariances in SI (see the module docstring).

    model: "full" (eq. 3.14-3.16 with FLC and linear terms) or "simplified" (Fig. 3.6 set-up).
    sparsity: add the scalar sparsity observation f_sp (eq. 3.25-3.28) — the SP-EKF.
    The defaults are eq. 3.37-3.39 as printed, lengths in metres (module docstring).
    """

    model: Literal["full", "simplified"] = param(
        "full", unit="", choices=("full", "simplified"), doc="full (eq. 3.14-3.16, FLC and linear terms) or simplified",
        eq="eq. 3.14-3.16",
    )  # fmt: skip
    sparsity: bool = param(True, unit="", doc="add the sparsity observation f_sp (the SP-EKF)", eq="eq. 3.25-3.28")
    flc_order: int = param(2, unit="", kind="int", lo=0, hi=4, doc="order n of the Fourier linear combiners", eq="eq. 3.14")
    rate_hz: float = 250.0  # the cycle rate (not a parameter)
    p0_angle: float = param(
        1e-6, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="P_xx,0 of the dimensionless states", eq="eq. 3.37a"
    )
    p0_length_m2: float = param(1e-6, unit="m²", lo=0.0, lo_open=True, hi=1e6, doc="P_xx,0 of the lengths", eq="eq. 3.37a")
    p0_attachment_m2: float | None = param(
        None, unit="m²", lo=0.0, lo_open=True, hi=1.0, nullable=True, doc="P_xx,0 of d_a,1 and d_a,2 only (null: p0_length_m2)"
    )
    q_input: float = param(1e-6, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="Q_WKI,ξ on the input quaternion", eq="eq. 3.37a")
    q_primary: float = param(1e-8, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="Q_WKI,p on ξ_a,1 and c_ξ", eq="eq. 3.37b, 3.38")
    q_secondary: float = param(1e-10, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="Q on c_FLC, κ and x_int", eq="eq. 3.38")
    q_length_m2: float = param(
        1e-10, unit="m²", lo=0.0, lo_open=True, hi=1e6, doc="Q on d_a,1, d_a,2, D_lin and D_FLC", eq="eq. 3.38"
    )
    r_translation_m2: float = param(
        1e-6, unit="m²", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,d on the translation input", eq="eq. 3.37c"
    )
    r_h_constraint: float = param(
        1e-6, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,h of the rotation constraint", eq="eq. 3.37c"
    )
    r_h_translation_m2: float = param(
        1e-6, unit="m²", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,h of the translation residual", eq="eq. 3.37c"
    )
    r_h_norm: float = param(1e-6, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,h of ‖ξ_a1‖ − 1", eq="eq. 3.37c")
    r_h_integral: float = param(1.0, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,h of the Euler integral", eq="eq. 3.37c")
    r_sp: float = param(1.0, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="R_WKI,sp of the sparsity observation", eq="eq. 3.39")
    a_sp: float = param(
        10.0, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="a_sp for dimensionless sparse parameters", eq="eq. 3.39"
    )
    a_sp_length: float = param(10.0, unit="1/m", lo=0.0, lo_open=True, hi=1e6, doc="a_sp for lengths", eq="eq. 3.39")
    b_sp: float = param(0.0, unit="1", lo=-1e6, hi=1e6, doc="b_sp of the sparsity function", eq="eq. 3.27")
    c_sp: float = param(1e-5, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="c_sp of the sparsity function", eq="eq. 3.27")
    c_sp0: float = param(1e-5, unit="1", lo=0.0, lo_open=True, hi=1e6, doc="c_sp0 of the sparsity function", eq="eq. 3.27")
    c_int_s: float | None = param(
        None, unit="s", lo=0.0, lo_open=True, hi=1.0, nullable=True, doc="step of the Euler integral (null: 1 / rate)",
        eq="eq. 3.33",
    )  # fmt: skip
    secondary_release_steps: int = param(
        0, unit="steps", kind="int", lo=0, hi=10_000_000, doc="full model: FLC/linear terms frozen until this step (0: the text)"
    )
    quat_norm_tolerance: float = param(
        0.05, unit="1", lo=0.0, lo_open=True, hi=0.5, hi_open=True, doc="a step whose ‖ξ_a1‖ leaves 1 ± this is rejected"
    )
    sparse_zero_tol: float = param(1e-3, unit="1", lo=0.0, hi=1.0, doc="|a_sp·x| below this counts as zero in reports")
    xi_a1_0: tuple[float, float, float, float] = param(
        (1.0, 0.0, 0.0, 0.0), unit="1", shape=(4,), lo=-1.0, hi=1.0, doc="initial ξ_a,1, a unit quaternion [w, x, y, z]"
    )
    d_a1_0: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="m", shape=(3,), lo=-0.3, hi=0.3, doc="initial d_a,1 (IMU1 → W1)"
    )
    d_a2_0: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="m", shape=(3,), lo=-0.3, hi=0.3, doc="initial d_a,2 (W2 → IMU2)"
    )
    c_xi_0: float = param(0.0, unit="1", lo=-10.0, hi=10.0, doc="initial c_ξ of the rotation constraint", eq="eq. 3.6")
    layout: WKILayout = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self, "wki")
        if not self.rate_hz > 0.0:
            raise ConfigError("must be positive", field="wki.rate_hz")
        n0 = math.sqrt(sum(v * v for v in self.xi_a1_0))
        if abs(n0 - 1.0) > 1e-6:
            raise ConfigError("initial ξ_a1 must be a unit quaternion", field="wki.xi_a1_0")
        object.__setattr__(self, "layout", WKILayout(full=self.model == "full", order=self.flc_order))

    @property
    def c_int(self) -> float:
        return 1.0 / self.rate_hz if self.c_int_s is None else self.c_int_s

    @property
    def n_obs(self) -> int:
        return 9 if self.sparsity else 8

    def initial_state(self) -> tuple[Array, Array]:
        """x̄_0 (n,) and P_xx,0 (n, n)."""
        L = self.layout
        x = np.zeros(L.n)
        x[0:4] = self.xi_a1_0
        x[4] = self.c_xi_0
        x[L.i_da1 : L.i_da1 + 3] = self.d_a1_0
        x[L.i_da2 : L.i_da2 + 3] = self.d_a2_0
        p = np.where(L.length_mask(), self.p0_length_m2, self.p0_angle)
        if self.p0_attachment_m2 is not None:
            p[L.i_da1 : L.i_da1 + 3] = p[L.i_da2 : L.i_da2 + 3] = self.p0_attachment_m2
        return x, np.diag(p)

    def q_params(self) -> Array:
        """Diagonal of Q_WKI,p over all n states (eq. 3.37b / 3.38 in SI)."""
        L = self.layout
        q = np.full(L.n, self.q_secondary)
        q[0:5] = self.q_primary
        q[L.length_mask()] = self.q_length_m2
        return q

    def r_diag(self) -> Array:
        """Diagonal of H_v R H_vᵀ + R_h (+ R_sp): the pseudo-observation noise (eq. 3.33)."""
        r = (
            [self.r_h_constraint]
            + [self.r_h_translation_m2 + self.r_translation_m2] * 3
            + [self.r_h_norm]
            + [self.r_h_integral] * 3
        )
        if self.sparsity:
            r.append(self.r_sp)
        return np.asarray(r)

    def secondary_indices(self) -> NDArray[np.int64]:
        """The FLC and linear-term states (empty for the simplified model)."""
        return self.layout.sparse_indices()

    def sparse_weights(self) -> tuple[NDArray[np.int64], Array, Array]:
        """(indices, a_sp, b_sp) over p_wrist,sp."""
        L = self.layout
        idx = L.sparse_indices()
        lm = L.length_mask()
        a = np.where(lm[idx], self.a_sp_length, self.a_sp)
        return idx, a, np.full(idx.size, self.b_sp)


@dataclass(frozen=True)
class WKIEstimate:
    """One step's result. rho (2,) [ρ_WFE, ρ_RUD] rad; xi_a1 (4,); c_xi; d_a1, d_a2 (3,) m;
    ok False when the step was rejected (state untouched); status names the reason."""

    rho: Array
    kappa: Array
    xi_a1: Array
    c_xi: float
    d_a1: Array
    d_a2: Array
    ok: bool
    status: str


# ----------------------------------------------------------------------------- numba kernel


@nb.njit(cache=True)
def _wki_step(
    x: Array, P: Array, xi_end_in: Array, d_end: Array,
    lay: Array, qp: Array, q_in: float, c_int: float, r_diag: Array,
    sp_idx: Array, sp_a: Array, sp_b: Array, c_sp: float, c_sp0: float, use_sp: bool, tol: float,
    xh: Array, Ph: Array, h: Array, H: Array, PHt: Array, S: Array, Ls: Array, K: Array,
) -> int:  # fmt: skip
    """One SP-EKF step in place. Returns a status code (0 = ok) and leaves x, P untouched otherwise."""
    n = x.shape[0]
    my = h.shape[0]
    i_k = lay[8]
    i_int = lay[9]
    for i in range(4):
        if not np.isfinite(xi_end_in[i]):
            return 1
    for i in range(3):
        if not np.isfinite(d_end[i]):
            return 1
    nrm = np.sqrt(xi_end_in[0] ** 2 + xi_end_in[1] ** 2 + xi_end_in[2] ** 2 + xi_end_in[3] ** 2)
    if abs(nrm - 1.0) > tol:
        return 2
    xi_end = xi_end_in / nrm
    # ---- predict (eq. 3.32c): parameters constant, κ from the input, integral accumulates
    kap = np.empty(3)
    Ga = np.empty((3, 4))
    Ge = np.empty((3, 4))
    wki_predict_kappa(x[0:4], xi_end, kap, Ga, Ge)
    for i in range(n):
        xh[i] = x[i]
    for j in range(3):
        xh[i_k + j] = kap[j]
        xh[i_int + j] = x[i_int + j] + c_int * kap[j]
    # P̂ = F P Fᵀ + F_w Q_ξ F_wᵀ + Q_p with F = I except rows κ (= Ga on ξ_a1 cols, 0 elsewhere)
    # and rows x_int (= c·Ga on ξ_a1 cols, I on x_int cols).
    M = np.empty((6, n))  # rows of F P for κ (0..2) and x_int (3..5)
    for j in range(n):
        for a in range(3):
            s = 0.0
            for k in range(4):
                s += Ga[a, k] * P[k, j]
            M[a, j] = s
            M[3 + a, j] = c_int * s + P[i_int + a, j]
    for i in range(n):
        for j in range(n):
            Ph[i, j] = P[i, j]
    dyn = np.empty(6, dtype=np.int64)
    for a in range(3):
        dyn[a] = i_k + a
        dyn[3 + a] = i_int + a
    for r in range(6):
        for j in range(n):
            Ph[dyn[r], j] = M[r, j]
            Ph[j, dyn[r]] = M[r, j]
    for r in range(6):
        for c in range(6):
            # (F P Fᵀ)[r, c] = Σ_k M[r, k] F[c, k]
            s = 0.0
            fac = 1.0 if c < 3 else c_int
            for k in range(4):
                s += M[r, k] * Ga[c % 3, k] * fac
            if c >= 3:
                s += M[r, i_int + c - 3]
            Ph[dyn[r], dyn[c]] = s
    # input-noise term: F_w = [Ge; c·Ge] on the dynamic rows
    for r in range(6):
        fr = 1.0 if r < 3 else c_int
        for c in range(6):
            fc = 1.0 if c < 3 else c_int
            s = 0.0
            for k in range(4):
                s += Ge[r % 3, k] * Ge[c % 3, k]
            Ph[dyn[r], dyn[c]] += q_in * fr * fc * s
    for i in range(n):
        Ph[i, i] += qp[i]
    # ---- observe at x̂ (eq. 3.32d-e) and update with target 0 (eq. 3.22)
    wki_observe(xh, d_end, lay, sp_idx, sp_a, sp_b, c_sp, c_sp0, use_sp, h, H)
    for i in range(n):
        for r in range(my):
            s = 0.0
            for k in range(n):
                s += Ph[i, k] * H[r, k]
            PHt[i, r] = s
    for a in range(my):
        for b in range(my):
            s = 0.0
            for k in range(n):
                s += H[a, k] * PHt[k, b]
            S[a, b] = s
        S[a, a] += r_diag[a]
    for a in range(my):
        for b in range(a):
            v = 0.5 * (S[a, b] + S[b, a])
            S[a, b] = v
            S[b, a] = v
    if not chol_factor(S, Ls):
        return 3
    chol_solve_rows(Ls, PHt, K)  # K = P̂Hᵀ S⁻¹ (S symmetric)
    xn = np.empty(n)
    for i in range(n):
        s = xh[i]
        for r in range(my):
            s -= K[i, r] * h[r]
        xn[i] = s
        if not np.isfinite(s):
            return 4
    # P = P̂ − K (P̂ Hᵀ)ᵀ, kept symmetric
    for i in range(n):
        for j in range(i, n):
            s = Ph[i, j]
            for r in range(my):
                s -= K[i, r] * PHt[j, r]
            if not np.isfinite(s):
                return 4
            Ph[i, j] = s
    # commit: normalize ξ_a1 (the post() step), write x and P
    qn = np.sqrt(xn[0] ** 2 + xn[1] ** 2 + xn[2] ** 2 + xn[3] ** 2)
    sgn = 1.0 if xn[0] >= 0.0 else -1.0
    for i in range(4):
        xn[i] = sgn * xn[i] / qn
    for i in range(n):
        x[i] = xn[i]
        for j in range(i, n):
            v = Ph[i, j]
            P[i, j] = v
            P[j, i] = v
    return 0


# ----------------------------------------------------------------------------- Python API


class _Schedule:
    """Staged identification (our addition, docs/wki.md): the secondary parameters (c_FLC,
    D_lin, D_FLC) start frozen at zero — zero covariance and process noise — so the filter first
    identifies the primary parameters exactly like the simplified model; at
    ``secondary_release_steps`` they are released with their P_xx,0 and Q_WKI,p, and the primary
    parameters' covariance is reset to its P_xx,0 (decorrelated), because it collapsed on a model
    that could not represent the data and would otherwise lock the primaries in."""

    def __init__(self, config: WKIConfig) -> None:
        self.idx = config.secondary_indices()
        L = config.layout
        self.primary = np.r_[0:5, L.i_da1 : L.i_da1 + 6]
        _, P0 = config.initial_state()
        self.p0 = np.diag(P0)[self.idx].copy()
        self.p0_primary = np.diag(P0)[self.primary].copy()
        self.q = config.q_params()[self.idx].copy()
        self.release = config.secondary_release_steps if self.idx.size else 0
        self.frozen = False

    def start(self, P: Array, qp: Array) -> None:
        if self.release > 0:
            P[self.idx, :] = 0.0
            P[:, self.idx] = 0.0
            qp[self.idx] = 0.0
            self.frozen = True

    def before_step(self, steps_done: int, P: Array, qp: Array) -> None:
        if self.frozen and steps_done >= self.release:
            P[self.idx, self.idx] = self.p0
            qp[self.idx] = self.q
            P[self.primary, :] = 0.0
            P[:, self.primary] = 0.0
            P[self.primary, self.primary] = self.p0_primary
            self.frozen = False


class WristKinematicsIdentifier:
    """Real-time WKI (ch. 3). Holds the EKF state x (n,) and covariance P (n, n)."""

    def __init__(self, config: WKIConfig | None = None) -> None:
        self.config = config or WKIConfig()
        c = self.config
        L = c.layout
        self.layout = L
        self.x, self.P = c.initial_state()
        self._lay = L.ints()
        self._qp = c.q_params()
        self._r = c.r_diag()
        self._sp = c.sparse_weights()
        n, my = L.n, c.n_obs
        self._xh = np.zeros(n)
        self._Ph = np.zeros((n, n))
        self._h = np.zeros(my)
        self._H = np.zeros((my, n))
        self._PHt = np.zeros((n, my))
        self._S = np.zeros((my, my))
        self._Ls = np.zeros((my, my))
        self._K = np.zeros((n, my))
        self.steps = 0
        self.rejected = 0
        self._kap = np.zeros(3)
        self._G1 = np.zeros((3, 4))
        self._G2 = np.zeros((3, 4))
        self._schedule = _Schedule(self.config)
        self._schedule.start(self.P, self._qp)

    @property
    def n_states(self) -> int:
        return self.layout.n

    @property
    def n_parameters(self) -> int:
        return self.layout.n_params

    def step(self, xi_a_end: Array, d_a_end: Array) -> WKIEstimate:
        """One filter step with the measured A1→A2 rotation (4,) and translation (3,) m."""
        xi = np.ascontiguousarray(xi_a_end, dtype=np.float64)
        d = np.ascontiguousarray(d_a_end, dtype=np.float64)
        if xi.shape != (4,) or d.shape != (3,):
            raise ConfigError("xi_a_end must be (4,) and d_a_end (3,)", field="wki.step")
        c = self.config
        self._schedule.before_step(self.steps, self.P, self._qp)
        code = _wki_step(
            self.x, self.P, xi, d, self._lay, self._qp, c.q_input, c.c_int, self._r,
            self._sp[0], self._sp[1], self._sp[2], c.c_sp, c.c_sp0, c.sparsity, c.quat_norm_tolerance,
            self._xh, self._Ph, self._h, self._H, self._PHt, self._S, self._Ls, self._K,
        )  # fmt: skip
        if code == 0:
            self.steps += 1
        else:
            self.rejected += 1
        return self.estimate(ok=code == 0, status=STATUS[code])

    def estimate(self, *, ok: bool = True, status: str = "ok") -> WKIEstimate:
        L, x = self.layout, self.x
        k = x[L.i_kappa : L.i_kappa + 3].copy()
        return WKIEstimate(
            rho=np.array([k[0], k[2]]),
            kappa=k,
            xi_a1=x[0:4].copy(),
            c_xi=float(x[4]),
            d_a1=x[L.i_da1 : L.i_da1 + 3].copy(),
            d_a2=x[L.i_da2 : L.i_da2 + 3].copy(),
            ok=ok,
            status=status,
        )

    def rho_from(self, xi_a_end: Array) -> Array:
        """ρ (2,) [ρ_WFE, ρ_RUD] = κ(ξ*_a,1 ⊗ ξ_a,end) (eq. 3.11) with the current ξ_a,1: the
        cheap output between parameter updates when the filter runs at a divisor of the cycle
        rate (DESIGN.md §8). Equals ``step(...).rho`` when evaluated right after a step."""
        kap = self._kap
        wki_predict_kappa(self.x[0:4], np.asarray(xi_a_end, dtype=np.float64), kap, self._G1, self._G2)
        return np.array([kap[0], kap[2]])

    # -- model queries with the current parameters
    def linearize(self, xi_a_end: Array, d_a_end: Array) -> tuple[Array, Array]:
        """The pseudo-observation h (n_obs,) of eq. 3.32d-e (target 0) and its Jacobian H
        (n_obs, n) with respect to the state, at the current parameters and the κ that ξ_a,end
        (4,) implies; d_a,end (3,) in m. Rows: r_λ,wrist,est, d_a,end,est − d_a,end (3),
        ‖ξ_a,1‖ − 1, x_int (3)[, f_sp]. The state is not changed."""
        L, c = self.layout, self.config
        xs = self.x.copy()
        kap = np.empty(3)
        wki_predict_kappa(
            xs[0:4], np.asarray(xi_a_end, float) / np.linalg.norm(xi_a_end), kap, np.empty((3, 4)), np.empty((3, 4))
        )
        xs[L.i_kappa : L.i_kappa + 3] = kap
        h = np.zeros(c.n_obs)
        H = np.zeros((c.n_obs, L.n))
        wki_observe(xs, np.asarray(d_a_end, float), self._lay, *self._sp, c.c_sp, c.c_sp0, c.sparsity, h, H)
        return h, H

    def predict_d_a_end(self, xi_a_end: Array) -> Array:
        """d_a,end,est (3,) of eq. 3.15 for a measured rotation ξ_a,end, with current parameters."""
        return self.linearize(xi_a_end, np.zeros(3))[0][1:4].copy()

    def constraint_residual(self, xi_a_end: Array) -> float:
        """r_λ,wrist,est of eq. 3.16 at the wrist rotation implied by ξ_a,end."""
        return float(self.linearize(xi_a_end, np.zeros(3))[0][0])

    def parameters(self) -> dict[str, object]:
        """Named parameter values (SI)."""
        L, x = self.layout, self.x
        out: dict[str, object] = {
            "xi_a1": x[0:4].tolist(),
            "c_xi": float(x[4]),
            "d_a1_m": x[L.i_da1 : L.i_da1 + 3].tolist(),
            "d_a2_m": x[L.i_da2 : L.i_da2 + 3].tolist(),
        }
        if L.full:
            out["c_flc"] = x[L.i_cflc : L.i_cflc + L.m].tolist()
            out["d_linear_m_per_rad"] = x[L.i_dlin : L.i_dlin + 6].reshape(2, 3).T.tolist()
            out["d_flc_m"] = x[L.i_dflc : L.i_dflc + 3 * L.m].reshape(L.m, 3).T.tolist()
        return out

    def sparse_fraction_zero(self) -> float:
        """Fraction of p_wrist,sp with |a_sp·x| < sparse_zero_tol (1.0 for the simplified model)."""
        idx, a, b = self._sp
        if idx.size == 0:
            return 1.0
        return float(np.mean(np.abs(a * (self.x[idx] - b)) < self.config.sparse_zero_tol))

    def covariance_is_spd(self) -> bool:
        P = self.P
        if not np.allclose(P, P.T, rtol=0.0, atol=0.0):
            return False
        try:
            np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            return False
        return True


class WKIReference:
    """Plain, dense reference form of the same filter built on filterpy's ExtendedKalmanFilter
    (dense F, F_w, Q; filterpy's update). Slow; used to check the fast form step by step."""

    def __init__(self, config: WKIConfig | None = None) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        self.config = config or WKIConfig()
        c = self.config
        L = c.layout
        self.layout = L
        self.ekf = ExtendedKalmanFilter(dim_x=L.n, dim_z=c.n_obs)
        x0, P0 = c.initial_state()
        self.ekf.x = x0.reshape(-1, 1)
        self.ekf.P = P0
        self.ekf.R = np.diag(c.r_diag())
        self._lay = L.ints()
        self._sp = c.sparse_weights()
        qp = c.q_params()
        self._schedule = _Schedule(c)
        self._schedule.start(self.ekf.P, qp)
        self._qdiag = qp
        self.steps = 0

    @property
    def x(self) -> Array:
        return np.asarray(self.ekf.x[:, 0])

    @property
    def P(self) -> Array:
        return np.asarray(self.ekf.P)

    def step(self, xi_a_end: Array, d_a_end: Array) -> None:
        c, L = self.config, self.layout
        self._schedule.before_step(self.steps, self.ekf.P, self._qdiag)
        self.steps += 1
        xi = np.asarray(xi_a_end, float) / np.linalg.norm(xi_a_end)
        x = self.x.copy()
        kap = np.empty(3)
        Ga = np.empty((3, 4))
        Ge = np.empty((3, 4))
        wki_predict_kappa(x[0:4], xi, kap, Ga, Ge)
        n = L.n
        F = np.eye(n)
        ik, ii = L.i_kappa, L.i_int
        F[ik : ik + 3, :] = 0.0
        F[ik : ik + 3, 0:4] = Ga
        F[ii : ii + 3, 0:4] = c.c_int * Ga
        Fw = np.zeros((n, 4))
        Fw[ik : ik + 3] = Ge
        Fw[ii : ii + 3] = c.c_int * Ge
        xp = x.copy()
        xp[ik : ik + 3] = kap
        xp[ii : ii + 3] = x[ii : ii + 3] + c.c_int * kap
        # predict (eq. 3.21b), written out: filterpy's predict() is linear
        self.ekf.x = xp.reshape(-1, 1)
        self.ekf.P = F @ self.ekf.P @ F.T + c.q_input * Fw @ Fw.T + np.diag(self._qdiag)
        d = np.asarray(d_a_end, float)

        def HJ(xc: Array) -> Array:
            h = np.zeros(c.n_obs)
            H = np.zeros((c.n_obs, n))
            wki_observe(np.ascontiguousarray(xc[:, 0]), d, self._lay, *self._sp, c.c_sp, c.c_sp0, c.sparsity, h, H)
            return H

        def hx(xc: Array) -> Array:
            h = np.zeros(c.n_obs)
            H = np.zeros((c.n_obs, n))
            wki_observe(np.ascontiguousarray(xc[:, 0]), d, self._lay, *self._sp, c.c_sp, c.c_sp0, c.sparsity, h, H)
            return h.reshape(-1, 1)

        self.ekf.update(np.zeros((c.n_obs, 1)), HJ, hx)
        xq = self.ekf.x[:4, 0]
        xq = xq / np.linalg.norm(xq)
        if xq[0] < 0:
            xq = -xq
        self.ekf.x[:4, 0] = xq
