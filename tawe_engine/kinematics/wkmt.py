"""The 6-DOF wrist kinematics measurement tool, WKMT (sec. 3.2.3, Table 3.1, eq. 3.29-3.31).

Chain A1 → J1 … J6 → A2 with joint angles ρ_WKMT (6,). Only ρ1..ρ4 carry encoders; ρ5, ρ6
follow from the IMU rotation Ω_a,end (eq. 3.30-3.31), after which d_a,end follows from the
chain, giving the WKI input u_WKI = [ξ_a,end; d_a,end] (eq. 3.29).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tawe_engine import geometry as geo

__all__ = [
    "WKMTGeometry",
    "wkmt_forward",
    "wkmt_jacobian",
    "wkmt_measurement",
    "wkmt_measurement_two_imus",
    "wkmt_unmeasured_angles",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class WKMTGeometry:
    """Link translations of Table 3.1 (m, parent axes)."""

    d_j1_j2: tuple[float, float, float] = (0.01, 0.04, 0.035)
    d_j2_j3: tuple[float, float, float] = (-0.003, 0.0, 0.0)
    d_j3_j4: tuple[float, float, float] = (0.0, 0.0, 0.12)
    d_j4_j5: tuple[float, float, float] = (0.0, 0.12, 0.0)
    d_j5_j6: tuple[float, float, float] = (0.0, 0.0, -0.02)


_AXES = ("z", "y", "x", "x", "x", "z")
_UNIT = {"x": 0, "y": 1, "z": 2}


def _walk(rho: Array, geom: WKMTGeometry | None) -> tuple[Array, Array, Array, Array]:
    """The chain of Table 3.1 from A1 to A2: (Ω_a,end (3,3), d_a,end (3,), the joint axes (6, 3)
    and the joint origins (6, 3), all in Frame A1)."""
    g = geom or WKMTGeometry()
    offsets = [(0.0, 0.0, 0.0), g.d_j1_j2, g.d_j2_j3, g.d_j3_j4, g.d_j4_j5, g.d_j5_j6]
    R = np.eye(3)
    p = np.zeros(3)
    axes = np.zeros((6, 3))
    origins = np.zeros((6, 3))
    for k in range(6):
        p = p + R @ np.asarray(offsets[k])
        axes[k] = R[:, _UNIT[_AXES[k]]]  # the joint turns about its own axis, before its rotation
        origins[k] = p
        R = R @ geo.rot_axis(_AXES[k], float(rho[k]))
    return R, p, axes, origins  # J6 → A2 is the identity


def wkmt_forward(rho: Array, geom: WKMTGeometry | None = None) -> tuple[Array, Array]:
    """(Ω_a,end (3,3), d_a,end (3,)) of A2 in A1 for joint angles ρ (6,) (Table 3.1)."""
    R, p, _, _ = _walk(rho, geom)
    return R, p


def wkmt_jacobian(rho: Array, geom: WKMTGeometry | None = None) -> tuple[Array, Array, Array]:
    """(Ω_a,end (3,3), d_a,end (3,), J (6,6)) for joint angles ρ (6,): the chain's geometric
    Jacobian in Frame A1, J = [J_v; J_ω] with ḋ_a,end = J_v ρ̇ and ω_a,end = J_ω ρ̇ (column k:
    [a_k × (d_a,end − o_k); a_k] for joint k's axis a_k through o_k)."""
    R, p, axes, origins = _walk(rho, geom)
    J = np.zeros((6, 6))
    J[:3] = np.cross(axes, p - origins).T
    J[3:] = axes.T
    return R, p, J


def wkmt_unmeasured_angles(rho14: Array, R_a_end: Array) -> tuple[float, float]:
    """ρ5, ρ6 from the four encoders and the IMU rotation (eq. 3.30-3.31).

    Ω_56 = (Ω_z(ρ1) Ω_y(ρ2) Ω_x(ρ3) Ω_x(ρ4))ᵀ Ω_a,end = Ω_x(ρ5) Ω_z(ρ6). We use atan2 for
    the arctangents of eq. 3.31 so that the full angle range is recovered.
    """
    R14 = geo.rot_z(rho14[0]) @ geo.rot_y(rho14[1]) @ geo.rot_x(rho14[2]) @ geo.rot_x(rho14[3])
    Z = R14.T @ R_a_end
    rho5 = float(np.arctan2(-Z[1, 2], Z[2, 2]))
    rho6 = float(np.arctan2(-Z[0, 1], Z[0, 0]))
    return rho5, rho6


def wkmt_measurement(rho14: Array, xi_a_end: Array, geom: WKMTGeometry | None = None) -> tuple[Array, Array]:
    """u_WKI = (ξ_a,end (4,), d_a,end (3,)) from four encoder angles and the IMU quaternion."""
    R = geo.quat_to_matrix(geo.quat_normalize(xi_a_end))
    r5, r6 = wkmt_unmeasured_angles(rho14, R)
    _, d = wkmt_forward(np.array([*rho14, r5, r6]), geom)
    return geo.quat_normalize(xi_a_end), d


def wkmt_measurement_two_imus(
    rho14: Array, q_imu_a1: Array, q_imu_a2: Array, geom: WKMTGeometry | None = None
) -> tuple[Array, Array]:
    """u_WKI from the four encoders and the WKMT's two IMUs (sec. 3.2.3): their orientations in
    the world, q_imu_a1 (4,) of Frame A1 and q_imu_a2 (4,) of Frame A2 [w,x,y,z], give
    ξ_a,end = q_imu_a1* ⊗ q_imu_a2; then as :func:`wkmt_measurement`."""
    xi = geo.quat_mul(geo.quat_conj(geo.quat_normalize(q_imu_a1)), geo.quat_normalize(q_imu_a2))
    return wkmt_measurement(rho14, xi, geom)
