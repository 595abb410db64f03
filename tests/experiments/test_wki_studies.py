"""The full WKI model of sec. 3.3.3 from the text's start: zeros, identity ξ_a,1, all 113
parameters free, the covariances of eq. 3.38-3.39 as printed (lengths in metres)."""

from __future__ import annotations

import numpy as np

from experiments.wki_data import D_A1, ReferenceModel
from experiments.wki_studies import (
    _batch_fit,
    _envelope_grid,
    _equivalent,
    _full_case,
    _full_data,
    l1_least_squares,
)
from tawe_engine.estimation.wki import WKIConfig


def test_reference_1_is_identified_and_sp_ekf_finds_the_attachments() -> None:
    """Fig. 3.7a / 3.8c-d: after 3·10⁴ clean steps the SP-EKF model is within 1.5 mm over the
    circumduction envelope with |r| < 0.01 over ≥ 95 % of it, and it places d_a,1 and d_a,2
    several times closer to the truth than the regular EKF, which spreads them over the FLC;
    c_ξ lands nearer the value the data define (the least-squares one, −0.63 at these angles)."""
    model = ReferenceModel("wrwr", 2)
    xi, d = _full_data(model, 30000, 2)
    grid = _envelope_grid(5.0)
    eq = _equivalent(xi, d)
    assert -0.7 < eq["c_xi"] < -0.55  # WRWR: −0.5 for small angles only
    sp, *_ = _full_case(WKIConfig(), model, xi, d, grid, -0.5, D_A1, eq)
    ekf, *_ = _full_case(WKIConfig(sparsity=False), model, xi, d, grid, -0.5, D_A1, eq)
    assert sp["rejected_steps"] == ekf["rejected_steps"] == 0
    assert sp["max_d_err_mm_in_envelope"] <= 1.5
    assert sp["fraction_envelope_r_below_0_01"] >= 0.95
    assert sp["sparse_fraction_zero"] >= 0.5 > ekf["sparse_fraction_zero"]
    for key in ("d_a1_m", "d_a2_m"):
        assert ekf["primary_param_err"][key] > 3.0 * sp["primary_param_err"][key]
    assert ekf["primary_param_err"]["xi_a1"] > sp["primary_param_err"]["xi_a1"]
    sq, eq_err = sp["primary_param_err_equivalent"], ekf["primary_param_err_equivalent"]
    assert sq["c_xi"] < 0.05 < eq_err["c_xi"]
    assert sq["d_a1_m"] < 2e-3 and sq["d_a2_m"] < 2e-3  # the data's attachments, within 2 mm


def test_l1_least_squares_soft_thresholds_an_orthogonal_design() -> None:
    """For A = diag(s) the minimizer of ‖Aθ − y‖² + Σ lam|θ| is known in closed form:
    θ = sign(y)·max(|y|/s − lam/(2s²), 0); an unpenalized column is plain least squares."""
    rng = np.random.default_rng(1)
    s = rng.uniform(0.5, 3.0, 8)
    y = rng.normal(0.0, 1.0, 8)
    lam = np.r_[rng.uniform(0.0, 2.0, 7), 0.0]
    want = np.sign(y) * np.maximum(np.abs(y) / s - lam / (2 * s**2), 0.0)
    got = l1_least_squares(np.diag(s), y, lam)
    np.testing.assert_allclose(got, want, atol=1e-10)
    assert np.count_nonzero(got == 0.0) == np.count_nonzero(want == 0.0) > 0
    A = rng.normal(size=(40, 6))
    np.testing.assert_allclose(l1_least_squares(A, A @ np.arange(6.0), np.zeros(6)), np.arange(6.0), atol=1e-12)


def test_reference_2_batch_minimum_of_the_sp_ekf_cost_meets_the_text() -> None:
    """Reference 2, the SP-EKF's cost (eq. 3.26 with f_sp² ≈ Σ a_sp|x|, the text's weights)
    minimized over the whole record at the true ξ_a,1: within the text's 3 mm over the envelope
    and |r| < 0.01 over ≥ 95 % of it, most sparse terms zero and the attachments near what the
    data define. Plain least squares fits closer still but does not identify d_a,1 at all (the
    FLC's redundancy)."""
    model = ReferenceModel("fwtr", 3)
    xi, d = _full_data(model, 30000, 2)
    grid = _envelope_grid(5.0)
    eq = _equivalent(xi, d)
    l1 = _batch_fit(WKIConfig(), model, xi, d, grid, eq)
    ls = _batch_fit(WKIConfig(sparsity=False), model, xi, d, grid, eq)
    assert l1["max_d_err_mm_in_envelope"] <= 3.0
    assert l1["fraction_envelope_r_below_0_01"] >= 0.95
    assert l1["sparse_fraction_zero"] >= 0.8 > ls["sparse_fraction_zero"]
    assert l1["d_a1_err_equivalent_mm"] < 15.0 and l1["d_a2_err_equivalent_mm"] < 15.0
    assert ls["max_d_err_mm_in_envelope"] < 0.5 * l1["max_d_err_mm_in_envelope"]
    assert ls["d_a1_err_equivalent_mm"] > 50.0  # 1.7 m here: ill-conditioned, so only its size is asserted
