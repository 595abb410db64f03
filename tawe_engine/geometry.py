"""Rotations, quaternions, z-y-x Euler angles and homogeneous transforms (eq. 2.1-2.6).

Conventions (DESIGN.md §4):

* quaternions are ``[w, x, y, z]`` (scalar first), Hamilton product, so that
  ``quat_to_matrix(quat_mul(a, b)) == quat_to_matrix(a) @ quat_to_matrix(b)``;
* a rotation matrix ``R`` maps child-frame vectors into the parent frame: ``v_p = R @ v_c``;
* the default Euler angles are intrinsic z-y-x, stored as ``kappa = [kx, ky, kz]``
  and meaning ``R = Rz(kz) @ Ry(ky) @ Rx(kx)`` (eq. 2.3-2.4).

All functions take and return plain ``numpy`` arrays of float64. They allocate; the 250 Hz
path uses the numba kernels in :mod:`tawe_engine.dynamics.tree` instead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tawe_engine.errors import GeometryError

__all__ = [
    "IDENTITY_QUAT",
    "euler_zyx_body_rate_matrix",
    "euler_zyx_to_matrix",
    "euler_zyx_to_quat",
    "euler_zyx_world_rate_matrix",
    "matrix_to_euler_zyx",
    "matrix_to_quat",
    "quat_axis",
    "quat_conj",
    "quat_derivative",
    "quat_from_axis_angle",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_to_euler_zyx",
    "quat_to_matrix",
    "rot_axis",
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "transform",
    "transform_inverse",
]

Array = NDArray[np.float64]

IDENTITY_QUAT: Array = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY_QUAT.setflags(write=False)

_AXES = {"x": 0, "y": 1, "z": 2}


def _vec(v: ArrayLike, n: int, name: str) -> Array:
    a = np.asarray(v, dtype=np.float64)
    if a.shape[-1:] != (n,):
        raise GeometryError(f"{name} must have last dimension {n}, got shape {a.shape}")
    return a


def skew(w: ArrayLike) -> Array:
    """Skew-symmetric matrix with ``skew(w) @ v == cross(w, v)`` (eq. 2.5).

    w: (3,) -> (3, 3)
    """
    x, y, z = _vec(w, 3, "w")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rot_x(a: float) -> Array:
    """Elementary rotation Ω_x(a) about x, (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Array:
    """Elementary rotation Ω_y(a) about y, (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Array:
    """Elementary rotation Ω_z(a) about z, (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: str, a: float) -> Array:
    """Elementary rotation about ``axis`` in {"x", "y", "z"}."""
    if axis == "x":
        return rot_x(a)
    if axis == "y":
        return rot_y(a)
    if axis == "z":
        return rot_z(a)
    raise GeometryError(f"axis must be 'x', 'y' or 'z', got {axis!r}")


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions; broadcasts over leading axes."""
    a = _vec(a, 4, "a")
    b = _vec(b, 4, "b")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: ArrayLike) -> Array:
    """Conjugate ξ* = [w, -x, -y, -z] (eq. 2.2a)."""
    q = _vec(q, 4, "q")
    return np.asarray(q * np.array([1.0, -1.0, -1.0, -1.0]), dtype=np.float64)


def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion q/‖q‖ (eq. 2.2b); raises :class:`GeometryError` for ‖q‖ ≈ 0."""
    q = _vec(q, 4, "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise GeometryError("cannot normalize a zero quaternion")
    return np.asarray(q / n, dtype=np.float64)


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix Ω(ξ) of a unit quaternion (eq. 2.2c). q: (4,) -> (3, 3)."""
    w, x, y, z = _vec(q, 4, "q")
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (w * y + x * z)],
            [2.0 * (w * z + x * y), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: ArrayLike) -> Array:
    """Unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method). R: (3, 3) -> (4,)."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise GeometryError(f"R must be (3, 3), got {m.shape}")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise GeometryError("R is not a proper rotation matrix")
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = np.asarray(q / np.linalg.norm(q), dtype=np.float64)
    return q if q[0] >= 0.0 else -q


def quat_from_axis_angle(axis: ArrayLike, angle: float) -> Array:
    """Quaternion [cos(a/2), sin(a/2)·n] for a rotation of ``angle`` about unit ``axis``."""
    n = _vec(axis, 3, "axis")
    norm = np.linalg.norm(n)
    if norm < 1e-12:
        raise GeometryError("rotation axis must be non-zero")
    h = 0.5 * angle
    return np.concatenate([[np.cos(h)], np.sin(h) * n / norm])


def quat_axis(axis: str, angle: float) -> Array:
    """Quaternion of the elementary rotation about ``axis`` in {"x", "y", "z"}."""
    if axis not in _AXES:
        raise GeometryError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    q = np.zeros(4)
    q[0] = np.cos(0.5 * angle)
    q[1 + _AXES[axis]] = np.sin(0.5 * angle)
    return q


def quat_rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vector v by unit quaternion q: ``Ω(q) @ v``. v: (3,) -> (3,)."""
    v = _vec(v, 3, "v")
    p = np.concatenate([[0.0], v])
    return quat_mul(quat_mul(q, p), quat_conj(q))[1:]


def euler_zyx_to_matrix(kappa: ArrayLike) -> Array:
    """Ω(κ) = Ω_z(κz) Ω_y(κy) Ω_x(κx) (eq. 2.4). kappa = [kx, ky, kz] -> (3, 3)."""
    kx, ky, kz = _vec(kappa, 3, "kappa")
    return rot_z(kz) @ rot_y(ky) @ rot_x(kx)


def euler_zyx_to_quat(kappa: ArrayLike) -> Array:
    """Quaternion qz(κz) ⊗ qy(κy) ⊗ qx(κx) of z-y-x Euler angles [kx, ky, kz]."""
    kx, ky, kz = _vec(kappa, 3, "kappa")
    return quat_mul(quat_mul(quat_axis("z", kz), quat_axis("y", ky)), quat_axis("x", kx))


def quat_to_euler_zyx(q: ArrayLike) -> Array:
    """z-y-x Euler angles κ(ξ) = [kx, ky, kz] of a unit quaternion (eq. 2.3).

    The asin argument is clipped to [-1, 1]. At gimbal lock (ky = ±π/2) the split between kx
    and kz is not unique; the returned angles still reproduce the rotation.
    """
    w, x, y, z = _vec(q, 4, "q")
    sin_ky = 2.0 * (w * y - x * z) / (w * w + x * x + y * y + z * z)
    if abs(sin_ky) > 1.0 - 1e-10:  # gimbal lock: only kz − kx (or kz + kx) is defined
        return matrix_to_euler_zyx(quat_to_matrix(quat_normalize(np.array([w, x, y, z]))))
    kx = np.arctan2(2.0 * (w * x + y * z), w * w - x * x - y * y + z * z)
    ky = np.arcsin(np.clip(sin_ky, -1.0, 1.0))
    kz = np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
    return np.array([kx, ky, kz])


def matrix_to_euler_zyx(R: ArrayLike) -> Array:
    """z-y-x Euler angles [kx, ky, kz] of a rotation matrix (same branch as eq. 2.3)."""
    m = np.asarray(R, dtype=np.float64)
    ky = np.arcsin(np.clip(-m[2, 0], -1.0, 1.0))
    if abs(m[2, 0]) < 1.0 - 1e-10:
        kx = np.arctan2(m[2, 1], m[2, 2])
        kz = np.arctan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: put everything into kz
        kx = 0.0
        kz = np.arctan2(-m[0, 1], m[1, 1])
    return np.array([kx, ky, kz])


def transform(R: ArrayLike, d: ArrayLike) -> Array:
    """Homogeneous transform T = [[Ω, d], [0, 1]] (eq. 2.1). -> (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = _vec(d, 3, "d")
    return T


def transform_inverse(T: ArrayLike) -> Array:
    """T⁻¹ = [[Ωᵀ, -Ωᵀ d], [0, 1]] (eq. 2.1)."""
    m = np.asarray(T, dtype=np.float64)
    R = m[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ m[:3, 3]
    return out


def quat_derivative(xi: ArrayLike, omega: ArrayLike) -> Array:
    """ξ̇ = ½ [0, ω] ⊗ ξ (eq. 2.6), ω the angular velocity of frame j in frame i axes."""
    w = _vec(omega, 3, "omega")
    return 0.5 * quat_mul(np.concatenate([[0.0], w]), xi)


def euler_zyx_body_rate_matrix(kappa: ArrayLike) -> Array:
    """E(κ) with body-frame angular velocity ω_b = E(κ) κ̇ for z-y-x angles [kx, ky, kz]."""
    kx, ky, _ = _vec(kappa, 3, "kappa")
    cx, sx, cy, sy = np.cos(kx), np.sin(kx), np.cos(ky), np.sin(ky)
    return np.array([[1.0, 0.0, -sy], [0.0, cx, cy * sx], [0.0, -sx, cy * cx]])


def euler_zyx_world_rate_matrix(kappa: ArrayLike) -> Array:
    """E_w(κ) with parent-frame angular velocity ω = E_w(κ) κ̇ (= Ω(κ) E(κ))."""
    return euler_zyx_to_matrix(kappa) @ euler_zyx_body_rate_matrix(kappa)
