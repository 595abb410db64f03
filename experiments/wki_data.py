"""Synthetic WKI data from the reference models of sec. 3.3 (eq. 3.34-3.36).

ξ_a,end = ξ_a,1 ⊗ ξ_wrist and d_a,end = d_a,1 + Ω_a,1 d_wrist + Ω_a,1 Ω_wrist d_a,2 (eq. 3.10,
3.35), for a quasi-periodic ρ(t) = [ρ_WFE, ρ_RUD] sampled at ``rate_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tawe_engine import geometry as geo
from tawe_engine.kinematics.wrist import WristModel, ellipsoid_d
from tawe_engine.signals import quasi_periodic

__all__ = ["D_A1", "D_A2", "D_A12", "D_LIN_REF2", "RADII", "XI_A1", "ReferenceModel", "make_motion", "synthesize"]

Array = NDArray[np.float64]

D_A1 = np.array([0.01, 0.12, -0.01])  # eq. 3.34 (m)
D_A2 = np.array([-0.02, 0.10, 0.01])
RADII = (0.03, 0.02, 0.025)
XI_A1 = geo.quat_normalize(np.array([0.9710, -0.1539, 0.1499, -0.1050]))  # eq. 3.36
D_A12 = np.array([0.0, 0.012, 0.0])  # offset between the two halves of WRWR (read as [0, 1.2, 0] cm)
D_LIN_REF2 = np.array([[0.0, 0.0], [0.0, -0.02], [0.0, 0.0]])  # eq. 3.35c, 2nd reference (m/rad)


@dataclass(frozen=True)
class ReferenceModel:
    """rotation: "frtw" | "fwtr" | "wrwr"; translation: 1 (none), 2 (half-offset), 3 (ellipsoid + linear)."""

    rotation: str = "frtw"
    translation: int = 1
    xi_a1: tuple[float, ...] = tuple(XI_A1)
    d_a1: tuple[float, ...] = tuple(D_A1)
    d_a2: tuple[float, ...] = tuple(D_A2)

    def kinematics(self, rho: Array) -> tuple[Array, Array]:
        """ξ_a,end (n, 4) and d_a,end (n, 3) for ρ (n, 2)."""
        w = WristModel(self.rotation)
        xi_a1 = np.asarray(self.xi_a1)
        d_a1, d_a2 = np.asarray(self.d_a1), np.asarray(self.d_a2)
        Ra1 = geo.quat_to_matrix(xi_a1)
        n = rho.shape[0]
        xi = np.empty((n, 4))
        d = np.empty((n, 3))
        for k in range(n):
            L = w.local(rho[k])
            xi[k] = geo.quat_mul(xi_a1, L.quat)
            if self.translation == 1:
                dw = np.zeros(3)
            elif self.translation == 2:
                dw = geo.rot_x(rho[k, 0] / 2) @ geo.rot_z(rho[k, 1] / 2) @ D_A12  # eq. 3.35b
            else:
                dw = ellipsoid_d(L.R, RADII) + D_LIN_REF2 @ rho[k]  # eq. 3.35c
            d[k] = d_a1 + Ra1 @ dw + Ra1 @ L.R @ d_a2
        return xi, d


def make_motion(
    rng: np.random.Generator,
    n: int,
    rate_hz: float = 250.0,
    *,
    amplitude_deg: tuple[float, float] = (55.0, 25.0),
    offset_deg: tuple[float, float] = (0.0, 0.0),
) -> Array:
    """Quasi-periodic wrist motion ρ (n, 2) (Fig. 3.5): random harmonics scaled so that each DOF
    reaches exactly offset ± amplitude over the run (its largest excursion equals amplitude)."""
    f = [list(np.linspace(0.13, 0.61, 6)), list(np.linspace(0.11, 0.53, 6))]
    qp = quasi_periodic(rng, f, [1.0, 1.0], normalize_peak=False)
    t = np.arange(n) / rate_hz
    y = qp(t).T
    y = y / np.max(np.abs(y), axis=0) * np.radians(amplitude_deg)
    return np.asarray(y + np.radians(offset_deg), dtype=np.float64)


def synthesize(
    model: ReferenceModel, rng: np.random.Generator, n: int, rate_hz: float = 250.0, **kw: object
) -> tuple[Array, Array, Array]:
    """(ρ (n,2), ξ_a,end (n,4), d_a,end (n,3))."""
    rho = make_motion(rng, n, rate_hz, **kw)  # type: ignore[arg-type]
    xi, d = model.kinematics(rho)
    return rho, xi, d
