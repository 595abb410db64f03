"""KF-BMFLC: Kalman filtering with a band-limited multiple Fourier linear combiner (eq. 5.4).

State x = [s, ṡ, p_sin (N), p_cos (N)], the voluntary component s, its rate, and the BMFLC
amplitudes over frequencies f_k in [band_lo, band_hi] at ``resolution_hz`` (eq. 4.1-4.2):

    f:  s⁺ = s + ṡ / f_s,  ṡ⁺ = ṡ,  p⁺ = p  (+ w, covariance Q)            (eq. 5.4b)
    h:  μ = s + Σ_k p_sin,k sin(2π f_k t) + p_cos,k cos(2π f_k t) + v (R)  (eq. 5.4b)

The model is linear, so the Kalman filter is exact (no linearization). The prediction touches
only the first two rows/columns of P; the update is a rank-1 scalar-measurement update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = ["KFBMFLC", "BMFLCConfig"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BMFLCConfig:
    """Band 3-13 Hz at 0.1 Hz by default (sec. 5.1.2). q_* are per-step process-noise variances,
    r the measurement-noise variance (signal units², μ normalized to ≈ 0.5 amplitude)."""

    fs: float = 100.0
    band_lo_hz: float = 3.0
    band_hi_hz: float = 13.0
    resolution_hz: float = 0.1
    q_s: float = 0.0
    q_sdot: float = 1e-4
    q_p: float = 1e-5
    r: float = 1e-2
    p0_s: float = 1.0
    p0_p: float = 1e-2

    def __post_init__(self) -> None:
        if not (0 < self.band_lo_hz < self.band_hi_hz < self.fs / 2):
            raise ConfigError("band must satisfy 0 < lo < hi < fs/2", field="bmflc.band")
        if not self.resolution_hz > 0:
            raise ConfigError("must be positive", field="bmflc.resolution_hz")
        for name in ("q_s", "q_sdot", "q_p"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError("must be ≥ 0", field=f"bmflc.{name}")
        if not (self.r > 0 and self.p0_s > 0 and self.p0_p > 0):
            raise ConfigError("r, p0_s and p0_p must be positive", field="bmflc.r")

    def frequencies(self) -> Array:
        n = round((self.band_hi_hz - self.band_lo_hz) / self.resolution_hz) + 1
        return np.linspace(self.band_lo_hz, self.band_hi_hz, n)


@nb.njit(cache=True)
def _kf_step(x: Array, P: Array, w: Array, t: float, mu: float, dt: float, q: Array, r: float, H: Array, PH: Array) -> float:
    n = x.shape[0]
    N = w.shape[0]
    # predict: F = I except F[0, 1] = dt
    x[0] += dt * x[1]
    # P ← F P Fᵀ: row 0 += dt·row 1, then column 0 += dt·column 1
    for j in range(n):
        P[0, j] += dt * P[1, j]
    for i in range(n):
        P[i, 0] += dt * P[i, 1]
    for i in range(n):
        P[i, i] += q[i]
    # measurement row
    H[0] = 1.0
    H[1] = 0.0
    for k in range(N):
        H[2 + k] = np.sin(w[k] * t)
        H[2 + N + k] = np.cos(w[k] * t)
    S = r
    yhat = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * H[j]
        PH[i] = s
        yhat += H[i] * x[i]
    for i in range(n):
        S += H[i] * PH[i]
    innov = mu - yhat
    for i in range(n):
        x[i] += PH[i] * innov / S
    for i in range(n):
        ki = PH[i] / S
        for j in range(n):
            P[i, j] -= ki * PH[j]
    return float(x[0])


class KFBMFLC:
    """KF-BMFLC over n_channels independent channels; ``step(mu)`` -> voluntary estimate s."""

    def __init__(self, config: BMFLCConfig | None = None, n_channels: int = 1) -> None:
        self.config = config or BMFLCConfig()
        c = self.config
        self.freqs = c.frequencies()
        self._w = 2.0 * np.pi * self.freqs
        N = self.freqs.size
        self.n_states = 2 + 2 * N
        self.n_channels = n_channels
        self.x = np.zeros((n_channels, self.n_states))
        p0 = np.array([c.p0_s, c.p0_s] + [c.p0_p] * (2 * N))
        self.P = np.stack([np.diag(p0) for _ in range(n_channels)])
        self._q = np.array([c.q_s, c.q_sdot] + [c.q_p] * (2 * N))
        self._H = np.zeros(self.n_states)
        self._PH = np.zeros(self.n_states)
        self.k = 0
        self.flag = False
        self._started = np.zeros(n_channels, dtype=bool)
        self._out = np.zeros(n_channels)

    def step(self, mu: Array | float) -> Array | float:
        scalar = np.ndim(mu) == 0
        x = np.atleast_1d(np.asarray(mu, dtype=np.float64))
        if x.shape != (self.n_channels,):
            raise ConfigError(f"expected {self.n_channels} channel(s), got shape {np.shape(mu)}", field="vme.step")
        t = self.k / self.config.fs
        self.flag = not bool(np.all(np.isfinite(x)))
        for c in range(self.n_channels):
            if not np.isfinite(x[c]):
                continue  # hold the last estimate; the time still advances
            if not self._started[c]:
                self.x[c, 0] = x[c]
                self._started[c] = True
            self._out[c] = _kf_step(
                self.x[c], self.P[c], self._w, t, float(x[c]), 1.0 / self.config.fs, self._q, self.config.r, self._H, self._PH
            )
        self.k += 1
        return float(self._out[0]) if scalar else self._out.copy()
