"""Wrist models (eq. 2.11, 2.12, 3.1-3.9, 3.14-3.16, A.1-A.3)."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine import geometry as geo
from tawe_engine.errors import ConfigError
from tawe_engine.kinematics.wrist import (
    WristModel,
    ellipsoid_d_closed_form,
    ellipsoid_d_numeric,
    flc_size,
    flc_vector,
)

RNG = np.random.default_rng(12)
POSES = [np.array(p) for p in [(0.0, 0.0), (0.5, -0.3), (-1.0, 0.4), (1.2, 0.45), (-0.2, -0.7)]]


def _identified() -> WristModel:
    rng = np.random.default_rng(5)
    return WristModel(
        "identified",
        c_xi=-0.6,
        c_flc=tuple(rng.normal(0, 0.01, 24)),
        d_linear=tuple(map(tuple, rng.normal(0, 0.01, (3, 2)))),
        d_flc=tuple(map(tuple, rng.normal(0, 0.002, (3, 24)))),
    )


MODELS = [WristModel(k) for k in ("frtw", "fwtr", "wrwr", "ellipsoidal")] + [_identified()]


@pytest.mark.parametrize("rho", POSES)
def test_sequential_models_are_the_text_rotations(rho: np.ndarray) -> None:
    a, c = rho
    np.testing.assert_allclose(WristModel("frtw").rotation(rho), geo.rot_z(c) @ geo.rot_x(a), atol=1e-14)  # eq. 2.12
    np.testing.assert_allclose(WristModel("fwtr").rotation(rho), geo.rot_x(a) @ geo.rot_z(c), atol=1e-14)  # eq. 2.11
    half = geo.rot_x(a / 2) @ geo.rot_z(c / 2)
    np.testing.assert_allclose(WristModel("wrwr").rotation(rho), half @ half, atol=1e-14)  # eq. 3.5


@pytest.mark.parametrize("rho", POSES)
def test_quaternion_constraints_in_generating_angles(rho: np.ndarray) -> None:
    """r0 + c·sin(ρW/2)sin(ρR/2) = 0 with c = 1, −1, −1/2 (eq. 3.3, 3.4, 3.6), r0 = −ξ_y."""
    s = np.sin(rho[0] / 2) * np.sin(rho[1] / 2)
    for kind, c in (("frtw", 1.0), ("fwtr", -1.0), ("wrwr", -0.5)):
        r0 = -WristModel(kind).local(rho).quat[2]
        assert r0 + c * s == pytest.approx(0.0, abs=1e-14), kind
    # the ellipsoidal joint satisfies the basic constraint (eq. 3.1) and eq. 3.2
    q = WristModel("ellipsoidal").local(rho).quat
    assert q[2] == pytest.approx(0.0, abs=1e-14)
    k = geo.quat_to_euler_zyx(q)
    beta = 2 * np.arctan(-np.sin(rho[0] / 2) * np.sin(rho[1] / 2) / (np.cos(rho[0] / 2) * np.cos(rho[1] / 2)))
    np.testing.assert_allclose(k, [rho[0], beta, rho[1]], atol=1e-12)


@pytest.mark.parametrize("rho", POSES[1:])
def test_identified_model_satisfies_eq_3_16(rho: np.ndarray) -> None:
    w = _identified()
    L = w.local(rho)
    r = -L.quat[2] + w.c_xi * np.sin(rho[0] / 2) * np.sin(rho[1] / 2) + np.dot(w.c_flc, flc_vector(rho))
    assert r == pytest.approx(0.0, abs=1e-14)
    d_expected = np.asarray(w.d_linear) @ rho + np.asarray(w.d_flc) @ flc_vector(rho)  # eq. 3.14
    np.testing.assert_allclose(L.d, d_expected, atol=1e-15)


def test_flc_vector_layout() -> None:
    """eq. 3.12: vec([1; sin(kρR); cos(kρR)] [1, sin(kρW), cos(kρW)]) without the leading 1."""
    rho = np.array([0.3, -0.2])
    assert flc_size(2) == 24
    col = np.array([1.0, np.sin(-0.2), np.sin(-0.4), np.cos(-0.2), np.cos(-0.4)])
    row = np.array([1.0, np.sin(0.3), np.sin(0.6), np.cos(0.3), np.cos(0.6)])
    np.testing.assert_allclose(flc_vector(rho), np.outer(col, row).ravel(order="F")[1:], atol=1e-15)


@pytest.mark.cross_cpu
@pytest.mark.parametrize("w", MODELS, ids=lambda w: w.kind)
def test_local_jacobians_and_bias_terms_are_exact(w: WristModel) -> None:
    """Jw, Jd against central differences; aw, ad against d/dt along ρ(t) = ρ + ρ̇ t."""
    for rho in POSES[1:]:
        rd = np.array([0.7, -1.1])
        L = w.local(rho, rd)
        h = 1e-6
        for i in range(2):
            e = np.zeros(2)
            e[i] = h
            dR = (w.rotation(rho + e) - w.rotation(rho - e)) / (2 * h)
            W = dR @ L.R.T
            np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], L.Jw[:, i], atol=1e-8)
            np.testing.assert_allclose((w.translation(rho + e) - w.translation(rho - e)) / (2 * h), L.Jd[:, i], atol=1e-9)
        dt = 1e-5
        om = [w.local(rho + rd * s, rd).Jw @ rd for s in (dt, -dt)]
        dv = [w.local(rho + rd * s, rd).Jd @ rd for s in (dt, -dt)]
        np.testing.assert_allclose((om[0] - om[1]) / (2 * dt), L.aw, atol=1e-7)
        np.testing.assert_allclose((dv[0] - dv[1]) / (2 * dt), L.ad, atol=1e-8)
        np.testing.assert_allclose(geo.quat_to_matrix(L.quat), L.R, atol=1e-14)


@pytest.mark.cross_cpu
@pytest.mark.parametrize("radii", [(0.03, 0.02, 0.025), (0.02, 0.035, 0.015), (0.025, 0.025, 0.025)])
def test_ellipsoid_translation_three_ways(radii: tuple[float, float, float]) -> None:
    """Compact form (ours) = closed form A.1-A.3 = numeric solve of eq. 3.7 + 3.9."""
    w = WristModel("ellipsoidal", radii_m=radii)
    for rho in POSES:
        L = w.local(rho)
        d_ours = L.d + np.array([0.0, radii[1], 0.0])
        np.testing.assert_allclose(d_ours, ellipsoid_d_numeric(L.R, radii), atol=1e-12)
        np.testing.assert_allclose(d_ours, ellipsoid_d_closed_form(L.R, radii), atol=1e-12)
    if len(set(radii)) == 1:  # a ball joint: constant d (sec. 3.1.2)
        np.testing.assert_allclose(w.translation(np.array([0.7, -0.3])), 0.0, atol=1e-15)


def test_bad_models_are_rejected_with_the_field() -> None:
    with pytest.raises(ConfigError, match="wrist_model"):
        WristModel("ball")
    with pytest.raises(ConfigError, match="radii_m"):
        WristModel("ellipsoidal", radii_m=(0.03, -0.01, 0.02))
    with pytest.raises(ConfigError, match="c_flc"):
        WristModel("identified", c_flc=(0.0, 1.0))
