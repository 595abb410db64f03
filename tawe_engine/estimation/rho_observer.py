"""Extended-state observer of the wrist angles: ŷ and ẏ without differentiating the encoders.

The controller needs ẏ. Differencing y (from 12-bit encoders through the closed chain) over a
4 ms cycle turns one LSB of noise (1.5 mrad) into ~0.5 rad/s, and the stiff feedback passes it
to the servos (docs/control.md). This observer uses what the engine knows instead: the torque it
applied. Per DOF, with the y-space inertia M (the control-targeting model's M_ct at the neutral
pose, nominal hand) and the exoskeleton's generalized torque u_y = J_u,exo,yᵀ u_exo:

    ẏ = v,   M v̇ = u_y + d,   ḋ = w        x = [y, v, d] (3,)

where d, the *total disturbance*, lumps everything the engine does not model: the user's own
torque, the tremor, gravity, the off-diagonal coupling and the model's error. This is the linear
extended-state observer of active disturbance rejection control (Gao, "Scaling and bandwidth-
parameterization based controller tuning", ACC 2003), discretized exactly (zero-order hold on
u_y) and in predictor-corrector form, one cycle per measurement:

    x⁻_k = A x̂_{k−1} + B u_y,k−1                    (predict with the torque last applied)
    x̂_k = x⁻_k + L (y_k − x⁻_k,0)                   (correct with the measured y)

    A = [[1, h, h²/2M], [0, 1, h/M], [0, 0, 1]],  B = [h²/2M, h/M, 0]

L places the three poles of the estimation error e_k = (I − L C) A e_{k−1} at z = exp(−ω_o h),
ω_o = 2π ``bandwidth_hz`` (Ackermann's formula for the pair (A, C A)). One number sets the trade:
the error of v̂ to a disturbance falls off above ω_o, the measurement noise passed to v̂ rises
with it. Because u_y is known, the exoskeleton's own torque (its feedback included) moves ŷ, v̂
without lag, so the observer's poles add to the loop's instead of putting a filter's phase lag
inside it (separation); only the unknown torques are estimated with the observer's dynamics.

Shapes: y, u_y, ŷ, v̂, d̂ (n,); state (n, 3); gains L (n, 3). :meth:`RhoObserver.step` is the fast
form (a numba kernel, no allocation); :meth:`RhoObserver.step_reference` the plain numpy form it is
tested against step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = ["RhoObserver", "RhoObserverConfig", "eso_matrices"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RhoObserverConfig:
    """rate_hz: the cycle rate; inertia_kgm2 (n,): M per DOF; bandwidth_hz: ω_o / 2π."""

    rate_hz: float = 250.0
    inertia_kgm2: tuple[float, ...] = (0.0064, 0.0072)  # the published device's, neutral_inertia()
    bandwidth_hz: float = 15.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("must be positive", field="rho_observer.rate_hz")
        if not self.inertia_kgm2 or not all(math.isfinite(m) and m > 0 for m in self.inertia_kgm2):
            raise ConfigError("every inertia must be positive", field="rho_observer.inertia_kgm2")
        if not (math.isfinite(self.bandwidth_hz) and 0 < self.bandwidth_hz < self.rate_hz / 4):
            raise ConfigError("must be below a quarter of the cycle rate", field="rho_observer.bandwidth_hz")


def eso_matrices(inertia: float, h: float, bandwidth_hz: float) -> tuple[Array, Array, Array]:
    """(A (3,3), B (3,), L (3,)) of one DOF (module docstring): eig((I − L C) A) = exp(−ω_o h) ×3."""
    A = np.array([[1.0, h, h * h / (2.0 * inertia)], [0.0, 1.0, h / inertia], [0.0, 0.0, 1.0]])
    B = np.array([h * h / (2.0 * inertia), h / inertia, 0.0])
    C = np.array([1.0, 0.0, 0.0])
    z = math.exp(-2.0 * math.pi * bandwidth_hz * h)
    # the error x⁻ − x evolves as A (I − L C); its poles are those of the pair (A, C A): place
    # them with Ackermann's formula, L = φ(A) O⁻¹ e₃, φ(s) = (s − z)³, O = [C A; C A²; C A³]
    CA = C @ A
    obs = np.vstack([CA, CA @ A, CA @ A @ A])  # observability matrix O
    Az = A - z * np.eye(3)
    phi = Az @ Az @ Az
    L = phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    return A, B, np.asarray(L, dtype=np.float64)


class RhoObserver:
    """The observer over n DOFs (module docstring). ``reset(y)`` starts it at rest at y."""

    def __init__(self, config: RhoObserverConfig) -> None:
        self.config = c = config
        h = 1.0 / c.rate_hz
        n = len(c.inertia_kgm2)
        self.n = n
        mats = [eso_matrices(m, h, c.bandwidth_hz) for m in c.inertia_kgm2]
        self.A = np.ascontiguousarray(np.stack([m[0] for m in mats]))  # (n, 3, 3)
        self.B = np.ascontiguousarray(np.stack([m[1] for m in mats]))  # (n, 3)
        self.L = np.ascontiguousarray(np.stack([m[2] for m in mats]))  # (n, 3)
        self.x = np.zeros((n, 3))
        self.y_hat = np.zeros(n)
        self.v_hat = np.zeros(n)
        self.d_hat = np.zeros(n)
        self.started = False

    def reset(self, y: Array) -> None:
        self.x[:] = 0.0
        self.x[:, 0] = y
        self._publish()
        self.started = True

    def step(self, y: Array, u_y: Array) -> None:
        """One cycle: predict with u_y (n,), the generalized torque applied since the last
        measurement, correct with y (n,). Updates ``y_hat``, ``v_hat``, ``d_hat`` in place."""
        if not self.started:
            self.reset(y)
            return
        _eso_step(self.A, self.B, self.L, self.x, y, u_y, self.y_hat, self.v_hat, self.d_hat)

    def step_reference(self, y: Array, u_y: Array) -> None:
        """The same step in plain numpy (the reference the kernel is tested against)."""
        if not self.started:
            self.reset(y)
            return
        for i in range(self.n):
            pred = self.A[i] @ self.x[i] + self.B[i] * u_y[i]
            self.x[i] = pred + self.L[i] * (y[i] - pred[0])
        self._publish()

    def _publish(self) -> None:
        self.y_hat[:] = self.x[:, 0]
        self.v_hat[:] = self.x[:, 1]
        self.d_hat[:] = self.x[:, 2]


@nb.njit(cache=True)
def _eso_step(A: Array, B: Array, L: Array, x: Array, y: Array, u: Array, y_hat: Array, v_hat: Array, d_hat: Array) -> None:
    for i in range(x.shape[0]):
        p0 = A[i, 0, 0] * x[i, 0] + A[i, 0, 1] * x[i, 1] + A[i, 0, 2] * x[i, 2] + B[i, 0] * u[i]
        p1 = A[i, 1, 0] * x[i, 0] + A[i, 1, 1] * x[i, 1] + A[i, 1, 2] * x[i, 2] + B[i, 1] * u[i]
        p2 = A[i, 2, 0] * x[i, 0] + A[i, 2, 1] * x[i, 1] + A[i, 2, 2] * x[i, 2] + B[i, 2] * u[i]
        r = y[i] - p0
        x[i, 0] = p0 + L[i, 0] * r
        x[i, 1] = p1 + L[i, 1] * r
        x[i, 2] = p2 + L[i, 2] * r
        y_hat[i] = x[i, 0]
        v_hat[i] = x[i, 1]
        d_hat[i] = x[i, 2]
