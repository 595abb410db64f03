"""Low-pass filtering of the voluntary movement (sec. 5.1.1, eq. 5.2).

* :class:`CausalLowPass` — a streaming Butterworth IIR (3rd order, 1.5 Hz by default), one state
  per channel, transposed direct form II, no allocation per sample;
* :func:`zero_phase_lowpass` — the forward-backward (zero-phase) filter of a whole record, the
  non-causal reference lpf₀ used for scoring (eq. 5.7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = ["CausalLowPass", "LowPassConfig", "butterworth", "steady_state", "zero_phase_lowpass"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LowPassConfig:
    """order and cutoff_hz of the Butterworth design; fs the sampling rate (Hz)."""

    fs: float = 100.0
    cutoff_hz: float = 1.5
    order: int = 3

    def __post_init__(self) -> None:
        if not (self.fs > 0 and 0 < self.cutoff_hz < self.fs / 2):
            raise ConfigError("cutoff must lie in (0, fs/2)", field="lowpass.cutoff_hz")
        if not 1 <= self.order <= 8:
            raise ConfigError("order must be 1..8", field="lowpass.order")

    def coefficients(self) -> tuple[Array, Array]:
        """(b (order+1,), a (order+1,)) of the digital Butterworth low-pass (:func:`butterworth`)."""
        return butterworth(self.order, self.cutoff_hz / (self.fs / 2.0))


def butterworth(order: int, wn: float) -> tuple[Array, Array]:
    """The digital Butterworth low-pass of ``order`` N and cutoff ``wn`` (a fraction of Nyquist,
    in (0, 1)) by the bilinear transform with the cutoff prewarped, in scipy.signal.butter's
    steps (tests compare the two): analog prototype poles p_m = −exp(iπm/(2N)), m = −N+1, −N+3,
    …, N−1, scaled by Ω = 2f·tan(πwn/f) with f = 2; each maps to z = (2f + p)/(2f − p), the N
    zeros at infinity to z = −1, the gain Ω^N to Ω^N·Re(1/Π(2f − p)) (unit gain at DC).
    Returns (b (N+1,), a (N+1,)), a[0] = 1. Written here because importing scipy.signal costs
    ~1.3 s of CPU in every process that builds a pipeline."""
    if not 0.0 < wn < 1.0:
        raise ConfigError("the cutoff must lie in (0, 1) of Nyquist", field="lowpass.cutoff_hz")
    f = 2.0
    warped = 2 * f * np.tan(np.pi * wn / f)
    p = warped * -np.exp(1j * np.pi * np.arange(-order + 1, order, 2, dtype=np.float64) / (2 * order))
    fs2 = 2.0 * f
    p_z = (fs2 + p) / (fs2 - p)
    k_z = warped**order * np.real(1.0 / np.prod(fs2 - p))
    b = k_z * np.poly(-np.ones(order))
    a = np.poly(p_z)
    return np.asarray(np.real(b), dtype=np.float64), np.asarray(np.real(a), dtype=np.float64)


def steady_state(b: Array, a: Array) -> Array:
    """The transposed-direct-form-II state (n,) in which the filter (b, a) (n+1,) rests for a unit
    step held forever (as scipy.signal.lfilter_zi): solve (I − Aᵀ)·z = b[1:] − a[1:]·b[0], A the
    companion matrix of a (a[0] = 1)."""
    n = a.size - 1
    companion = np.zeros((n, n))
    companion[0, :] = -a[1:] / a[0]
    companion[1:, :-1] += np.eye(n - 1)
    rhs = b[1:] / a[0] - a[1:] / a[0] * (b[0] / a[0])
    return np.asarray(np.linalg.solve(np.eye(n) - companion.T, rhs), dtype=np.float64)


class CausalLowPass:
    """Streaming IIR low-pass over n_channels; the first sample initializes the steady state."""

    def __init__(self, config: LowPassConfig | None = None, n_channels: int = 1) -> None:
        self.config = config or LowPassConfig()
        self.b, self.a = self.config.coefficients()
        self._zi_unit = steady_state(self.b, self.a)
        self.n_channels = n_channels
        self.z = np.zeros((n_channels, self.config.order))
        self._started = False
        self._out = np.zeros(n_channels)

    def reset(self) -> None:
        self._started = False
        self.z[:] = 0.0

    def step(self, x: Array | float) -> Array:
        """Filter one sample per channel; returns a view of the (n_channels,) output."""
        xv = np.atleast_1d(np.asarray(x, dtype=np.float64))
        if not self._started:
            self.z[:] = xv[:, None] * self._zi_unit[None, :]
            self._started = True
        _lfilter_step(self.b, self.a, self.z, xv, self._out)
        return self._out


@nb.njit(cache=True)
def _lfilter_step(b: Array, a: Array, z: Array, x: Array, out: Array) -> None:
    """One sample of the transposed direct form II (as scipy.signal.lfilter) per channel."""
    n = b.shape[0] - 1
    for c in range(z.shape[0]):
        y = b[0] * x[c] + z[c, 0]
        for i in range(n - 1):
            z[c, i] = b[i + 1] * x[c] + z[c, i + 1] - a[i + 1] * y
        z[c, n - 1] = b[n] * x[c] - a[n] * y
        out[c] = y


def zero_phase_lowpass(x: Array, config: LowPassConfig | None = None) -> Array:
    """Forward-backward Butterworth filtering of a record x (n,) or (n, channels) (lpf₀, eq. 5.7)."""
    cfg = config or LowPassConfig()
    b, a = cfg.coefficients()
    from scipy.signal import filtfilt

    return np.asarray(filtfilt(b, a, np.asarray(x, dtype=np.float64), axis=0), dtype=np.float64)
