"""Property tests of the rotation algebra (eq. 2.1-2.6)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tawe_engine import geometry as geo
from tawe_engine.errors import GeometryError

angle = st.floats(-np.pi, np.pi, allow_nan=False)
comp = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def unit_quats(draw: st.DrawFn) -> np.ndarray:
    q = np.array([draw(comp) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    return q / np.linalg.norm(q)


@settings(max_examples=200, deadline=None)
@given(unit_quats(), unit_quats())
def test_product_matches_matrix_product(a: np.ndarray, b: np.ndarray) -> None:
    R = geo.quat_to_matrix(geo.quat_mul(a, b))
    np.testing.assert_allclose(R, geo.quat_to_matrix(a) @ geo.quat_to_matrix(b), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit_quats(), unit_quats(), unit_quats())
def test_group_axioms(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    np.testing.assert_allclose(geo.quat_mul(geo.quat_mul(a, b), c), geo.quat_mul(a, geo.quat_mul(b, c)), atol=1e-12)
    np.testing.assert_allclose(geo.quat_mul(a, geo.IDENTITY_QUAT), a, atol=1e-15)
    np.testing.assert_allclose(geo.quat_mul(a, geo.quat_conj(a)), geo.IDENTITY_QUAT, atol=1e-12)
    R = geo.quat_to_matrix(a)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit_quats())
def test_matrix_quaternion_round_trip(q: np.ndarray) -> None:
    q2 = geo.matrix_to_quat(geo.quat_to_matrix(q))
    # q and −q are the same rotation
    assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-10
    np.testing.assert_allclose(geo.quat_rotate(q, [1.0, 2.0, 3.0]), geo.quat_to_matrix(q) @ [1.0, 2.0, 3.0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_euler_round_trips(kx: float, ky: float, kz: float) -> None:
    k = np.array([kx, ky, kz])
    R = geo.euler_zyx_to_matrix(k)
    np.testing.assert_allclose(R, geo.rot_z(kz) @ geo.rot_y(ky) @ geo.rot_x(kx), atol=1e-14)  # eq. 2.4
    np.testing.assert_allclose(geo.quat_to_matrix(geo.euler_zyx_to_quat(k)), R, atol=1e-12)
    for k2 in (geo.quat_to_euler_zyx(geo.euler_zyx_to_quat(k)), geo.matrix_to_euler_zyx(R)):  # eq. 2.3
        np.testing.assert_allclose(np.angle(np.exp(1j * (k2 - k))), 0.0, atol=1e-9)  # equal modulo 2π


@pytest.mark.parametrize("ky", [np.pi / 2, -np.pi / 2])
@pytest.mark.parametrize("kx,kz", [(0.3, -0.7), (1.2, 0.4), (-2.0, 2.5)])
def test_gimbal_lock_reproduces_rotation(kx: float, ky: float, kz: float) -> None:
    """At ky = ±90° the angles are not unique, but the returned ones give the same rotation."""
    R = geo.euler_zyx_to_matrix([kx, ky, kz])
    for k2 in (geo.quat_to_euler_zyx(geo.euler_zyx_to_quat([kx, ky, kz])), geo.matrix_to_euler_zyx(R)):
        assert abs(k2[1]) == pytest.approx(np.pi / 2, abs=1e-6)
        np.testing.assert_allclose(geo.euler_zyx_to_matrix(k2), R, atol=1e-6)


def test_asin_argument_is_clipped() -> None:
    q = geo.euler_zyx_to_quat([0.0, np.pi / 2, 0.0]) * (1.0 + 1e-12)  # slightly non-unit
    assert np.all(np.isfinite(geo.quat_to_euler_zyx(q)))


@settings(max_examples=100, deadline=None)
@given(unit_quats(), st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_transform_inverse_and_rates(q: np.ndarray, d: list[float]) -> None:
    T = geo.transform(geo.quat_to_matrix(q), d)
    np.testing.assert_allclose(geo.transform_inverse(T) @ T, np.eye(4), atol=1e-12)  # eq. 2.1
    # eq. 2.5-2.6: integrate ξ̇ = ½[0, ω]⊗ξ over a short step and compare with the exact rotation
    w = np.array([0.3, -0.2, 0.5])
    h = 1e-6
    q_next = q + h * geo.quat_derivative(q, w)
    R_dot = (geo.quat_to_matrix(q_next) - geo.quat_to_matrix(q)) / h
    np.testing.assert_allclose(R_dot, geo.skew(w) @ geo.quat_to_matrix(q), atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(angle, st.floats(-1.4, 1.4), angle)
def test_euler_rate_matrices(kx: float, ky: float, kz: float) -> None:
    k = np.array([kx, ky, kz])
    kd = np.array([0.4, -0.3, 0.7])
    h = 1e-6
    R = geo.euler_zyx_to_matrix(k)
    Rd = (geo.euler_zyx_to_matrix(k + h * kd) - geo.euler_zyx_to_matrix(k - h * kd)) / (2 * h)
    W = Rd @ R.T  # skew(ω_world)
    w_world = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(geo.euler_zyx_world_rate_matrix(k) @ kd, w_world, atol=1e-7)
    np.testing.assert_allclose(geo.euler_zyx_body_rate_matrix(k) @ kd, R.T @ w_world, atol=1e-7)


def test_bad_input_is_named() -> None:
    with pytest.raises(GeometryError, match="zero quaternion"):
        geo.quat_normalize([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="last dimension 4"):
        geo.quat_mul([1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="proper rotation"):
        geo.matrix_to_quat(np.diag([1.0, 1.0, -1.0]))
