"""IMU tilt fusion: the gravity direction in the IMU frame from gyroscope + accelerometer
(sec. 6.1.1: the magnetometer is unusable next to the servos, so heading is not estimated).

A complementary filter on the unit vector ĝ (3,) (gravity, "down", IMU axes):

    predict   ĝ ← ĝ − dt (ω × ĝ)            a world-fixed vector seen from a frame rotating at ω
    correct   ĝ ← normalize(ĝ + α (−f/|f| − ĝ)),  α = dt / τ
    normalize

with f (3,) the accelerometer's specific force (f = a − g, so −f/|f| points down at rest). The
correction is skipped while | |f| − g | > accel_gate · g (the forearm is accelerating and f is
not a gravity measurement). τ trades gyro drift against accelerometer noise and tremor.
``tilt_rad`` returns (roll, pitch) of the IMU with respect to the horizontal, z-y-x convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = ["TiltConfig", "TiltEstimator"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TiltConfig:
    rate_hz: float = 250.0
    tau_s: float = 1.0
    accel_gate: float = 0.2
    g: float = 9.81

    def __post_init__(self) -> None:
        for name in ("rate_hz", "tau_s", "accel_gate", "g"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError("must be a positive finite number", field=f"tilt.{name}")
        if self.tau_s * self.rate_hz < 1.0:
            raise ConfigError("the time constant must be at least one sample", field="tilt.tau_s")


class TiltEstimator:
    """Preallocated complementary filter; ``step(gyro (3,), accel (3,))`` -> ĝ (3,) (a view)."""

    def __init__(self, config: TiltConfig | None = None) -> None:
        self.config = config or TiltConfig()
        self.dt = 1.0 / self.config.rate_hz
        self.alpha = self.dt / self.config.tau_s
        self.g_dir = np.array([0.0, 0.0, -1.0])
        self.initialized = False
        self.corrected = False

    def reset(self) -> None:
        self.g_dir[:] = (0.0, 0.0, -1.0)
        self.initialized = False

    def step(self, gyro: Array, accel: Array) -> Array:
        c = self.config
        if not self.initialized:
            fn = float(np.sqrt(accel @ accel))
            if fn > 0.0 and abs(fn - c.g) <= c.accel_gate * c.g:
                self.g_dir[:] = -accel / fn
                self.initialized = True
            return self.g_dir
        self.corrected = bool(_tilt_step(self.g_dir, gyro, accel, self.dt, self.alpha, c.g, c.accel_gate))
        return self.g_dir

    def tilt_rad(self) -> tuple[float, float]:
        """(roll, pitch): rotations about x then y that take the IMU's −z onto gravity."""
        gx, gy, gz = (float(v) for v in self.g_dir)
        return math.atan2(-gy, -gz), math.atan2(gx, math.hypot(gy, gz))


@nb.njit(cache=True)
def _tilt_step(g: Array, w: Array, f: Array, dt: float, alpha: float, g0: float, gate: float) -> bool:
    """Predict ĝ with the gyro, correct toward −f/|f| when |f| ≈ g, renormalize (module docstring)."""
    t0 = w[1] * g[2] - w[2] * g[1]
    t1 = w[2] * g[0] - w[0] * g[2]
    t2 = w[0] * g[1] - w[1] * g[0]
    g[0] -= dt * t0
    g[1] -= dt * t1
    g[2] -= dt * t2
    fn = np.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    usable = fn > 0.0 and abs(fn - g0) <= gate * g0
    if usable:
        for k in range(3):
            g[k] += alpha * (-f[k] / fn - g[k])
    n = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    for k in range(3):
        g[k] /= n
    return bool(usable)
