"""Reference planning r_y = f_r,y(t, y_vol) (eq. 5.3): the controller's goal trajectory from
the estimated voluntary motion, kept C² (r, ṙ, r̈ all continuous, bounded jerk) and inside the
range-of-motion limits.

Per DOF, the target y* = sat(y_vol) is y_vol smoothly saturated into [lo + margin, hi − margin]
(a tanh knee of width ``margin``), and r follows y* through a critically damped
constant-acceleration tracker (an α-β-γ filter, a type-3 loop: zero steady-state lag for
targets up to quadratic in t, so the planner adds no delay to slow voluntary motion)::

    predict  r ← r + dt ṙ + dt²/2 r̈,  ṙ ← ṙ + dt r̈
    e = y* − r
    correct  r ← r + α e,  ṙ ← ṙ + β e / dt,  r̈ ← r̈ + 2γ e / dt²
    α = 1 − θ³,  β = 1.5 (1 − θ)² (1 + θ),  γ = 0.5 (1 − θ)³,  θ = exp(−2π f_c dt)

(the three closed-loop poles at z = θ; ``tests/tawe_engine/control/test_reference.py`` checks
them). ṙ and r̈ change by bounded steps proportional to e, so r is a C² spline in the limit
dt → 0. Shapes: y_vol, r, ṙ, r̈ (n,).

:class:`PrescribedTrajectory` is the other source of r_y: a fixed harmonic trajectory given in
advance (the "arbitrarily defined" r_y of the ch. 4 TAWE study, sec. 4.4.2, and a
prescribed-motion mode), evaluated analytically — C^∞ — and refused at construction if its peak
bound leaves the range of motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError
from tawe_engine.schema import check_fields, param

__all__ = ["PrescribedTrajectory", "ReferenceConfig", "ReferencePlanner", "TrajectoryConfig"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceConfig:
    """lower/upper (n,) rad: the range the reference may use; cutoff_hz: tracker bandwidth."""

    rate_hz: float = 250.0  # the cycle rate (not a parameter)
    cutoff_hz: float = param(
        2.0, unit="Hz", lo=0.0, lo_open=True, hi=62.5, live=True, doc="bandwidth of the reference tracker (< rate / 4)",
        eq="eq. 5.3",
    )  # fmt: skip
    lower_rad: tuple[float, ...] = param(
        (math.radians(-70.0), math.radians(-35.0)), unit="rad", shape=(-1,), lo=-math.pi / 2, hi=math.pi / 2,
        doc="per DOF, the lowest angle the reference may use",
    )  # fmt: skip
    upper_rad: tuple[float, ...] = param(
        (math.radians(70.0), math.radians(25.0)), unit="rad", shape=(-1,), lo=-math.pi / 2, hi=math.pi / 2,
        doc="per DOF, the highest angle the reference may use",
    )  # fmt: skip
    margin_rad: float = param(
        math.radians(5.0), unit="rad", lo=0.0, lo_open=True, hi=0.5, doc="the reference slows down within this of a bound"
    )

    def __post_init__(self) -> None:
        check_fields(self, "reference")
        if not (self.rate_hz > 0 and 0 < self.cutoff_hz < self.rate_hz / 4):
            raise ConfigError("need 0 < cutoff_hz < rate_hz / 4", field="reference.cutoff_hz")
        if len(self.lower_rad) != len(self.upper_rad) or not self.lower_rad:
            raise ConfigError("lower_rad and upper_rad need one value per DOF", field="reference.lower_rad")
        for lo, hi in zip(self.lower_rad, self.upper_rad):
            if not hi - lo > 4.0 * self.margin_rad:
                raise ConfigError("each range must exceed four margins", field="reference.upper_rad")

    def gains(self) -> tuple[float, float, float]:
        th = math.exp(-2.0 * math.pi * self.cutoff_hz / self.rate_hz)
        return 1.0 - th**3, 1.5 * (1.0 - th) ** 2 * (1.0 + th), 0.5 * (1.0 - th) ** 3


class ReferencePlanner:
    """``reset(y)`` starts at rest at y; ``step(y_vol)`` advances one cycle; r, r_dot, r_ddot."""

    def __init__(self, config: ReferenceConfig | None = None) -> None:
        self.config = c = config or ReferenceConfig()
        n = len(c.lower_rad)
        self.n = n
        self.dt = 1.0 / c.rate_hz
        self.alpha, self.beta, self.gamma = c.gains()
        m = c.margin_rad
        self._lo = np.asarray(c.lower_rad) + m
        self._hi = np.asarray(c.upper_rad) - m
        self._m = m
        self.r = np.zeros(n)
        self.r_dot = np.zeros(n)
        self.r_ddot = np.zeros(n)
        self._target = np.zeros(n)

    def saturate(self, y: Array) -> Array:
        """Smooth saturation into [lo, hi] (identity well inside, C^∞, never outside)."""
        _saturate(np.asarray(y, dtype=np.float64), self._lo, self._hi, self._m, self._target)
        return self._target

    def reset(self, y: Array) -> None:
        self.r[:] = self.saturate(y)
        self.r_dot[:] = 0.0
        self.r_ddot[:] = 0.0

    def step(self, y_vol: Array) -> None:
        _track(
            np.asarray(y_vol, dtype=np.float64), self._lo, self._hi, self._m, self.dt, self.alpha, self.beta, self.gamma,
            self._target, self.r, self.r_dot, self.r_ddot,
        )  # fmt: skip


@nb.njit(cache=True)
def _saturate(y: Array, lo: Array, hi: Array, m: float, out: Array) -> None:
    for j in range(y.shape[0]):
        v = y[j]
        if v > hi[j] - m:
            v = hi[j] - m + m * np.tanh((v - hi[j] + m) / m)
        elif v < lo[j] + m:
            v = lo[j] + m - m * np.tanh((lo[j] + m - v) / m)
        out[j] = v


@nb.njit(cache=True)
def _track(
    y_vol: Array, lo: Array, hi: Array, m: float, dt: float, alpha: float, beta: float, gamma: float,
    target: Array, r: Array, rd: Array, rdd: Array,
) -> None:  # fmt: skip
    """One α-β-γ step toward sat(y_vol), then the hard ROM bound (the tracker can overshoot a
    saturated target by a little)."""
    _saturate(y_vol, lo, hi, m, target)
    for j in range(r.shape[0]):
        r[j] += dt * rd[j] + 0.5 * dt * dt * rdd[j]
        rd[j] += dt * rdd[j]
        e = target[j] - r[j]
        r[j] += alpha * e
        rd[j] += (beta / dt) * e
        rdd[j] += (2.0 * gamma / (dt * dt)) * e
        if r[j] > hi[j] + m:
            r[j], rd[j], rdd[j] = hi[j] + m, min(rd[j], 0.0), min(rdd[j], 0.0)
        elif r[j] < lo[j] - m:
            r[j], rd[j], rdd[j] = lo[j] - m, max(rd[j], 0.0), max(rdd[j], 0.0)


@dataclass(frozen=True)
class TrajectoryConfig:
    """r_j(t) = offset_j + Σ_k a_jk sin(2π f_jk t) + b_jk cos(2π f_jk t); freq_hz, a, b are
    (n, K) as nested tuples, offset (n,), rad and Hz."""

    freq_hz: tuple[tuple[float, ...], ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[tuple[float, ...], ...]
    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        f, a, b = (np.asarray(v, dtype=float) for v in (self.freq_hz, self.a, self.b))
        if f.ndim != 2 or f.shape != a.shape or f.shape != b.shape or f.shape[0] != len(self.offset):
            raise ConfigError("freq_hz, a, b must be (n, K) and offset (n,)", field="reference.trajectory")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ConfigError("must be finite", field="reference.trajectory")
        if np.any(f < 0.0):
            raise ConfigError("frequencies must be non-negative", field="reference.trajectory.freq_hz")


class PrescribedTrajectory:
    """``at(t)`` fills r, r_dot, r_ddot (n,) at engine time t (s) from the analytic derivatives."""

    def __init__(self, config: TrajectoryConfig, reference: ReferenceConfig | None = None) -> None:
        rc = reference or ReferenceConfig()
        self.config = config
        self._w = 2.0 * np.pi * np.asarray(config.freq_hz, dtype=float)
        self._a = np.asarray(config.a, dtype=float)
        self._b = np.asarray(config.b, dtype=float)
        self._off = np.asarray(config.offset, dtype=float)
        n = self._off.size
        if n != len(rc.lower_rad):
            raise ConfigError(f"needs {len(rc.lower_rad)} DOFs", field="reference.trajectory.offset")
        peak = np.sum(np.hypot(self._a, self._b), axis=1)
        lo, hi = np.asarray(rc.lower_rad), np.asarray(rc.upper_rad)
        if np.any(self._off - peak < lo) or np.any(self._off + peak > hi):
            raise ConfigError(
                f"the trajectory can reach {np.degrees(self._off - peak).round(1)}…{np.degrees(self._off + peak).round(1)}°,"
                f" outside the range {np.degrees(lo).round(1)}…{np.degrees(hi).round(1)}°",
                field="reference.trajectory",
            )
        self.r = np.zeros(n)
        self.r_dot = np.zeros(n)
        self.r_ddot = np.zeros(n)

    def at(self, t: float) -> None:
        _harmonic(t, self._w, self._a, self._b, self._off, self.r, self.r_dot, self.r_ddot)


@nb.njit(cache=True)
def _harmonic(t: float, w: Array, a: Array, b: Array, off: Array, r: Array, rd: Array, rdd: Array) -> None:
    for j in range(w.shape[0]):
        y = 0.0
        yd = 0.0
        ydd = 0.0
        for k in range(w.shape[1]):
            s = math.sin(w[j, k] * t)
            c = math.cos(w[j, k] * t)
            y += a[j, k] * s + b[j, k] * c
            yd += w[j, k] * (a[j, k] * c - b[j, k] * s)
            ydd -= w[j, k] * w[j, k] * (a[j, k] * s + b[j, k] * c)
        r[j] = off[j] + y
        rd[j] = yd
        rdd[j] = ydd
