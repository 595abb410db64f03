"""The hypothetical user controller: a PID on the wrist angles (eq. 4.15) and its
Routh-Hurwitz condition (eq. A.9).

As printed, eq. 4.15 reads u = −K_P(r − y) − …, which is destabilizing; eq. 4.16-4.17 (and the
stability proof in A.2) need ε = y − r, so u_user = −K_P(y − r) − K_I ∫(y − r) − K_D(ẏ − ṙ).
The plant integrates this law inside its RK4 stages (tawe_engine.dynamics.plant).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from tawe_engine.errors import ConfigError

__all__ = ["check_user_pid", "routh_hurwitz_margin"]


def routh_hurwitz_margin(kp: float, ki: float, kd: float, m_eigs: ArrayLike) -> float:
    """min over the eigenvalues z of M_y of K_P K_D − K_I z (> 0 is required, eq. A.9).

    The characteristic polynomials z s³ + K_D s² + K_P s + K_I (eq. A.9) are Hurwitz iff all
    coefficients are positive and K_P K_D > K_I z.
    """
    z = np.asarray(m_eigs, dtype=float)
    return float(np.min(kp * kd - ki * z))


def check_user_pid(kp: ArrayLike, ki: ArrayLike, kd: ArrayLike, m_eigs: ArrayLike) -> None:
    """Raise :class:`ConfigError` for gains that violate eq. A.9 on any DOF.

    kp, ki, kd: per-DOF scalar gains (n,); m_eigs: eigenvalues of M_y (kg·m²).
    """
    kp_a, ki_a, kd_a = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (kp, ki, kd))
    if np.any(kp_a <= 0) or np.any(ki_a <= 0) or np.any(kd_a <= 0):
        raise ConfigError("K_P, K_I and K_D must be positive (eq. 4.15)", field="user_pid")
    eigs = np.asarray(m_eigs, dtype=float)
    if np.any(eigs <= 0):
        raise ConfigError("M_y must be positive definite", field="user_pid")
    for j in range(kp_a.size):
        margin = routh_hurwitz_margin(kp_a[j], ki_a[j], kd_a[j], eigs)
        if margin <= 0.0:
            raise ConfigError(
                f"DOF {j}: K_P·K_D = {kp_a[j] * kd_a[j]:.4g} must exceed K_I·z_M = {ki_a[j] * eigs.max():.4g} (Routh-Hurwitz, eq. A.9)",
                field="user_pid",
            )
