"""Tremor-band shaping of the feedback: a gain and one peaking biquad on χ before the feedback law.

The shipped IO-RAC feedback, u_fb = −c_R1 (J_wᵀJ_w + K_χ) χ with χ = ε̇ + K_ε ε, has the same
gain at every frequency, so the one stiffness that removes the tremor band's power (3-7 Hz)
also passes the encoders' noise above 15 Hz to the servos and puts the loop's crossover near
15 Hz with a 3.4 dB gain margin (docs/control.md, ``tawe experiment loop-margins``). Shaping
gives the feedback its gain where the tremor is and less elsewhere (issue #23):

    χ_fb = F(z) χ,   F(z) = g · PK(z; f₀, Q, G)                 (n,) → (n,), per DOF

with PK the peaking filter of the Audio EQ Cookbook (R. Bristow-Johnson): unity gain far from f₀,
gain 10^(G/20) at f₀, bandwidth set by Q, minimum phase (a lead below f₀, a lag above). With
g < 1 the loop is softer than the shipped one outside the band (less noise torque, a lower
crossover) and g·10^(G/20) > 1 stiffer inside it. Only the feedback term uses χ_fb: the
parameter update and the BMFLC keep χ (their phase compensation is χ's).

    A = 10^(G/40), ω₀ = 2π f₀ / f_s, α = sin ω₀ / (2Q)
    b = [1 + α A, −2 cos ω₀, 1 − α A] / a₀,   a = [1, −2 cos ω₀ / a₀, (1 − α / A) / a₀],
    a₀ = 1 + α / A

G = 0 and g = 1 is the identity (the default: the text's feedback). :meth:`FeedbackShaping.step`
is the fast form (transposed direct form II, the low-pass's numba kernel, no allocation);
:meth:`FeedbackShaping.step_reference` the direct form I in plain Python it is tested against
step by step; :func:`shaping_response` F(e^{jωh}) for the loop analysis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError
from tawe_engine.estimation.lowpass import _lfilter_step, steady_state

__all__ = ["FeedbackShaping", "FeedbackShapingConfig", "peaking_biquad", "shaping_response"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FeedbackShapingConfig:
    """rate_hz: the cycle rate; gain: g; peak_hz, peak_q, peak_gain_db: f₀, Q, G (module docstring)."""

    rate_hz: float = 250.0
    gain: float = 1.0
    peak_hz: float = 5.0
    peak_q: float = 1.0
    peak_gain_db: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("must be positive", field="feedback_shaping.rate_hz")
        if not (math.isfinite(self.gain) and 0 < self.gain <= 10):
            raise ConfigError("must lie in (0, 10]", field="controller.fb_gain")
        if not (math.isfinite(self.peak_hz) and 0 < self.peak_hz < self.rate_hz / 2):
            raise ConfigError("must lie between 0 and the Nyquist rate", field="controller.fb_peak_hz")
        if not (math.isfinite(self.peak_q) and 0.1 <= self.peak_q <= 20):
            raise ConfigError("must lie in [0.1, 20]", field="controller.fb_peak_q")
        if not (math.isfinite(self.peak_gain_db) and -40 <= self.peak_gain_db <= 40):
            raise ConfigError("must lie in [-40, 40] dB", field="controller.fb_peak_gain_db")

    @property
    def identity(self) -> bool:
        return self.gain == 1.0 and self.peak_gain_db == 0.0


def peaking_biquad(rate_hz: float, peak_hz: float, q: float, gain_db: float) -> tuple[Array, Array]:
    """(b (3,), a (3,)), a[0] = 1, of the peaking filter (module docstring)."""
    amp = 10.0 ** (gain_db / 40.0)
    w0 = 2.0 * math.pi * peak_hz / rate_hz
    alpha = math.sin(w0) / (2.0 * q)
    a0 = 1.0 + alpha / amp
    b = np.array([1.0 + alpha * amp, -2.0 * math.cos(w0), 1.0 - alpha * amp]) / a0
    a = np.array([1.0, -2.0 * math.cos(w0) / a0, (1.0 - alpha / amp) / a0])
    return b, a


def _coefficients(c: FeedbackShapingConfig) -> tuple[Array, Array]:
    b, a = peaking_biquad(c.rate_hz, c.peak_hz, c.peak_q, c.peak_gain_db)
    return np.ascontiguousarray(c.gain * b), np.ascontiguousarray(a)


def shaping_response(config: FeedbackShapingConfig, f_hz: Array) -> NDArray[np.complex128]:
    """F(e^{j 2π f / f_s}) at the frequencies f_hz (m,) → (m,) complex."""
    b, a = _coefficients(config)
    zi = np.exp(-2j * np.pi * np.asarray(f_hz, dtype=float) / config.rate_hz)
    return np.asarray((b[0] + b[1] * zi + b[2] * zi**2) / (a[0] + a[1] * zi + a[2] * zi**2))


class FeedbackShaping:
    """F over n DOFs. The first sample starts each channel at rest on it (the filter's steady
    state for a constant input), so switching the controller on does not kick the feedback."""

    def __init__(self, config: FeedbackShapingConfig, n: int) -> None:
        self.config = config
        self.b, self.a = _coefficients(config)
        self.dc_gain = float(np.sum(self.b) / np.sum(self.a))  # = g
        self._zi_unit = steady_state(self.b, self.a)  # the TDF-II state at rest on a unit input
        self.n = n
        self.z = np.zeros((n, 2))  # transposed direct form II state
        self.out = np.zeros(n)
        self._hist = np.zeros((n, 4))  # direct form I: x[k−1], x[k−2], y[k−1], y[k−2]
        self._started = False

    def reset(self) -> None:
        self._started = False

    def _start(self, x: Array) -> None:
        """Both forms' state for the constant input x (the output g·x), as CausalLowPass starts."""
        self.z[:] = x[:, None] * self._zi_unit[None, :]
        y = self.dc_gain * x
        self._hist[:] = np.column_stack([x, x, y, y])
        self._started = True

    def step(self, x: Array) -> Array:
        """χ (n,) → χ_fb (n,), a view reused between calls."""
        if not self._started:
            self._start(x)
        _lfilter_step(self.b, self.a, self.z, x, self.out)
        return self.out

    def step_reference(self, x: Array) -> Array:
        """The same filter as :meth:`step` in direct form I, plain Python (the reference form)."""
        if not self._started:
            self._start(x)
        b, a, h = self.b, self.a, self._hist
        for i in range(self.n):
            y = b[0] * x[i] + b[1] * h[i, 0] + b[2] * h[i, 1] - a[1] * h[i, 2] - a[2] * h[i, 3]
            h[i] = (x[i], h[i, 0], y, h[i, 2])
            self.out[i] = y
        return self.out
