"""SVR-VME: voluntary movement estimation by least-squares support vector regression
(sec. 5.2, eq. 5.5-5.26).

Per channel and per training update (every ``update_every`` samples):

* feature at time j: the time-delay window ℓ(μ_j) = [μ_j, μ_{j−1}, …, μ_{j−m_lag}] (eq. 5.5);
* target: the causal low-pass output at time j + m_future, which approximates the zero-lag
  low-pass value at j because the causal filter lags by about m_future samples (DESIGN.md §5);
* the last m_vol pairs form the LS-SVR system (eq. 5.14-5.15) with the RBF kernel (eq. 5.16)

      [ K + c_Q I   1 ] [θ]   [r]
      [ 1ᵀ          0 ] [b] = [0]

  solved through A⁻¹ = (K + c_Q I)⁻¹: b = 1ᵀA⁻¹r / 1ᵀA⁻¹1, θ = A⁻¹(r − b1);
* the estimate at time k is β_k = Σ_i θ_i K(ℓ(μ_k), ℓ_i) + b (eq. 5.17-5.18).

A⁻¹ is kept up to date over the sliding window in O(m_vol²) per update (and A itself, so that
each solve gets one step of iterative refinement): removing the oldest pair
is the Schur-complement downdate G − f fᵀ/e, adding the newest the bordering update of eq.
5.19-5.22 (the same block-inverse identities the text uses in eq. 5.19-5.26, applied to A instead
of the bordered Π, with the bias solved afterwards). :meth:`SVRVME.direct_solution` is the
direct-solve reference form.

Guards: a non-finite sample holds the last estimate and raises ``flag``; training resumes once
the windows hold only valid samples again. If a bordering pivot falls below ``pivot_floor``
(ill-conditioning), A⁻¹ is rebuilt by a direct inverse (counted in ``refreshes``); the condition
number of A is available from :meth:`SVRVME.condition_number`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError
from tawe_engine.estimation.lowpass import CausalLowPass, LowPassConfig

__all__ = ["SVRVME", "SVRVMEConfig"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SVRVMEConfig:
    """Defaults are the text's (sec. 5.3: m_vol 200, m_lag 50, m_future 10, c_Q 1e3, c_K 0.1,
    a training update every 2nd sample at 100 Hz). ``lowpass`` gives the training targets."""

    fs: float = 100.0
    m_vol: int = 200
    m_lag: int = 50
    m_future: int = 10
    c_q: float = 1e3
    c_k: float = 0.1
    update_every: int = 2
    lowpass_cutoff_hz: float = 1.5
    lowpass_order: int = 3
    pivot_floor: float = 1e-12
    refresh_every: int = 0  # rebuild A⁻¹ directly every N updates (0 = only when ill-conditioned)

    def __post_init__(self) -> None:
        for name in ("m_vol", "m_lag", "update_every"):
            if getattr(self, name) < 1:
                raise ConfigError("must be ≥ 1", field=f"svr.{name}")
        if self.m_future < 0:
            raise ConfigError("must be ≥ 0", field="svr.m_future")
        for name in ("fs", "c_q", "c_k"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError("must be a positive finite number", field=f"svr.{name}")
        LowPassConfig(fs=self.fs, cutoff_hz=self.lowpass_cutoff_hz, order=self.lowpass_order)

    @property
    def lowpass(self) -> LowPassConfig:
        return LowPassConfig(fs=self.fs, cutoff_hz=self.lowpass_cutoff_hz, order=self.lowpass_order)


@nb.njit(cache=True, fastmath=True)
def _kernel_vec(feats: Array, active: Array, x: Array, c_k2: float, out: Array) -> None:
    m, L = feats.shape
    for i in range(m):
        if active[i]:
            s = 0.0
            for j in range(L):
                d = feats[i, j] - x[j]
                s += d * d
            out[i] = np.exp(-s / c_k2)
        else:
            out[i] = 0.0


@nb.njit(cache=True)
def _insert(
    feats: Array, targ: Array, active: Array, Ainv: Array, Amat: Array, slot: int, x: Array, t: float,
    c_k2: float, c_q: float, floor: float, kv: Array, z: Array,
) -> bool:  # fmt: skip
    """Replace (or fill) ``slot`` with the pair (x, t), updating A⁻¹ (and A) in place. Rows and
    columns of inactive slots are kept at zero, so the loops need no masks. Returns False when the
    bordering pivot is below ``floor`` (the caller then rebuilds A⁻¹ directly)."""
    m = Ainv.shape[0]
    if active[slot]:
        # downdate: remove slot s, G ← G − f fᵀ / e
        inv_e = 1.0 / Ainv[slot, slot]
        for i in range(m):
            z[i] = Ainv[i, slot]
        z[slot] = 0.0
        for i in range(m):
            fi = z[i] * inv_e
            if fi != 0.0:
                for j in range(m):
                    Ainv[i, j] -= fi * z[j]
        active[slot] = False
        for i in range(m):
            Ainv[i, slot] = 0.0
            Ainv[slot, i] = 0.0
            Amat[i, slot] = 0.0
            Amat[slot, i] = 0.0
        targ[slot] = 0.0
    # bordering (eq. 5.19-5.22): new row k, diagonal 1 + c_Q
    _kernel_vec(feats, active, x, c_k2, kv)
    for i in range(m):
        s = 0.0
        for j in range(m):
            s += Ainv[i, j] * kv[j]
        z[i] = s
    d = 1.0 + c_q
    for i in range(m):
        d -= kv[i] * z[i]
    ok = d > floor
    g = 1.0 / d if ok else 0.0
    for i in range(m):
        gi = g * z[i]
        if gi != 0.0:
            for j in range(m):
                Ainv[i, j] += gi * z[j]
        Ainv[i, slot] = -gi
        Ainv[slot, i] = -gi
    Ainv[slot, slot] = g
    # keep A itself too, for one step of iterative refinement in _solve_bias
    for i in range(m):
        Amat[i, slot] = kv[i]
        Amat[slot, i] = kv[i]
    Amat[slot, slot] = 1.0 + c_q
    for j in range(feats.shape[1]):
        feats[slot, j] = x[j]
    targ[slot] = t
    active[slot] = True
    return ok


@nb.njit(cache=True, fastmath=True)
def _matvec(M: Array, v: Array, out: Array) -> None:
    n = M.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * v[j]
        out[i] = s


@nb.njit(cache=True)
def _solve_bias(Ainv: Array, Amat: Array, targ: Array, active: Array, theta: Array) -> float:
    """b = 1ᵀA⁻¹r / 1ᵀA⁻¹1 and θ = A⁻¹(r − b1) over the active slots (eq. 5.14), each solve
    with one step of iterative refinement (w += A⁻¹(rhs − A w)), which removes the round-off the
    recursive updates accumulate in A⁻¹."""
    m = Ainv.shape[0]
    ones = np.zeros(m)
    for i in range(m):
        if active[i]:
            ones[i] = 1.0
    u = np.empty(m)
    v = np.empty(m)
    res = np.empty(m)
    corr = np.empty(m)
    for rhs, w in ((ones, u), (targ, v)):
        _matvec(Ainv, rhs, w)
        _matvec(Amat, w, res)
        for i in range(m):
            res[i] = rhs[i] - res[i]
        _matvec(Ainv, res, corr)
        for i in range(m):
            w[i] += corr[i]
    den = 0.0
    num = 0.0
    for i in range(m):
        den += u[i]
        num += v[i]
    b = num / den if den != 0.0 else 0.0
    for i in range(m):
        theta[i] = v[i] - b * u[i]
    return b


@nb.njit(cache=True)
def _predict(feats: Array, active: Array, theta: Array, b: float, x: Array, c_k2: float, kv: Array) -> float:
    _kernel_vec(feats, active, x, c_k2, kv)
    s = b
    for i in range(theta.shape[0]):
        s += theta[i] * kv[i]
    return s


class _Channel:
    def __init__(self, cfg: SVRVMEConfig) -> None:
        L = cfg.m_lag + 1
        self.hist = np.zeros(cfg.m_lag + cfg.m_future + 1)  # newest first
        self.valid_run = 0
        self.feats = np.zeros((cfg.m_vol, L))
        self.targ = np.zeros(cfg.m_vol)
        self.active = np.zeros(cfg.m_vol, dtype=np.bool_)
        self.Ainv = np.zeros((cfg.m_vol, cfg.m_vol))
        self.Amat = np.zeros((cfg.m_vol, cfg.m_vol))
        self.theta = np.zeros(cfg.m_vol)
        self.b = 0.0
        self.next_slot = 0
        self.updates = 0
        self.kv = np.zeros(cfg.m_vol)
        self.z = np.zeros(cfg.m_vol)
        self.last = 0.0


class SVRVME:
    """SVR-VME over n_channels independent channels. ``step(mu)`` -> estimate, same shape."""

    def __init__(self, config: SVRVMEConfig | None = None, n_channels: int = 1) -> None:
        self.config = config or SVRVMEConfig()
        self.n_channels = n_channels
        self._lpf = CausalLowPass(self.config.lowpass, n_channels)
        self._ch = [_Channel(self.config) for _ in range(n_channels)]
        self._c_k2 = self.config.c_k**2
        self.k = 0
        self.flag = False
        self.refreshes = 0
        self._out = np.zeros(n_channels)
        self._stagger = max(1, self.config.update_every // max(1, n_channels)) if self.config.update_every > 1 else 0

    def _refresh(self, ch: _Channel) -> None:
        A = self._matrix(ch)
        idx = np.flatnonzero(ch.active)
        ch.Ainv[:] = 0.0
        ch.Ainv[np.ix_(idx, idx)] = np.linalg.inv(A)
        self.refreshes += 1

    def _matrix(self, ch: _Channel) -> Array:
        """A = K + c_Q I over the active pairs (direct form)."""
        F = ch.feats[ch.active]
        d2 = np.sum((F[:, None, :] - F[None, :, :]) ** 2, axis=2)
        return np.asarray(np.exp(-d2 / self._c_k2) + self.config.c_q * np.eye(F.shape[0]), dtype=np.float64)

    def step(self, mu: Array | float) -> Array | float:
        """One sample (float or (n_channels,)); returns the voluntary estimate of the same shape."""
        cfg = self.config
        scalar = np.ndim(mu) == 0
        if isinstance(mu, np.ndarray) and mu.ndim == 1 and mu.dtype == np.float64:
            x = mu  # the pipeline's case: no conversion
        else:
            x = np.atleast_1d(np.asarray(mu, dtype=np.float64))
        if x.shape != (self.n_channels,):
            raise ConfigError(f"expected {self.n_channels} channel(s), got shape {np.shape(mu)}", field="vme.step")
        finite = math.isfinite(sum(x.tolist()))  # NaN and ±Inf propagate (short vectors: cheaper than np.isfinite)
        self.flag = not finite
        if not finite:
            for c, ch in enumerate(self._ch):
                ch.valid_run = 0
                self._out[c] = ch.last
            self.k += 1
            return float(self._out[0]) if scalar else self._out.copy()
        r = self._lpf.step(x)
        need = cfg.m_lag + cfg.m_future + 1
        for c, ch in enumerate(self._ch):
            ch.hist[1:] = ch.hist[:-1]
            ch.hist[0] = x[c]
            ch.valid_run += 1
            # channels take their training pairs on staggered samples (same rate), so that the
            # costly recursive updates of several channels never land in the same cycle
            if ch.valid_run >= need and (self.k + c * self._stagger) % cfg.update_every == 0:
                feat = ch.hist[cfg.m_future : cfg.m_future + cfg.m_lag + 1]  # ℓ(μ_{k−m_future})
                ok = _insert(
                    ch.feats,
                    ch.targ,
                    ch.active,
                    ch.Ainv,
                    ch.Amat,
                    ch.next_slot,
                    feat,
                    float(r[c]),
                    self._c_k2,
                    cfg.c_q,
                    cfg.pivot_floor,
                    ch.kv,
                    ch.z,
                )
                ch.next_slot = (ch.next_slot + 1) % cfg.m_vol
                ch.updates += 1
                if not ok or (cfg.refresh_every and ch.updates % cfg.refresh_every == 0):
                    self._refresh(ch)
                ch.b = _solve_bias(ch.Ainv, ch.Amat, ch.targ, ch.active, ch.theta)
            if ch.valid_run >= cfg.m_lag + 1 and ch.updates > 0:  # a slot is active after the first insert
                est = _predict(ch.feats, ch.active, ch.theta, ch.b, ch.hist[: cfg.m_lag + 1], self._c_k2, ch.kv)
            else:
                est = float(r[c])  # warm-up: the causal low-pass until the model exists
            ch.last = est
            self._out[c] = est
        self.k += 1
        return float(self._out[0]) if scalar else self._out.copy()

    # -- reference form and diagnostics
    def direct_solution(self, channel: int = 0) -> tuple[Array, float]:
        """(θ over the active slots, b) from a direct solve of the bordered system (eq. 5.14)."""
        ch = self._ch[channel]
        A = self._matrix(ch)
        n = A.shape[0]
        Pi = np.zeros((n + 1, n + 1))
        Pi[:n, :n] = A
        Pi[:n, n] = 1.0
        Pi[n, :n] = 1.0
        sol = np.linalg.solve(Pi, np.concatenate([ch.targ[ch.active], [0.0]]))
        return sol[:n], float(sol[n])

    def recursive_solution(self, channel: int = 0) -> tuple[Array, float]:
        ch = self._ch[channel]
        return ch.theta[ch.active].copy(), ch.b

    def condition_number(self, channel: int = 0) -> float:
        """2-norm condition number of A = K + c_Q I for the current training set."""
        return float(np.linalg.cond(self._matrix(self._ch[channel])))
