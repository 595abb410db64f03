"""The full WKI model of sec. 3.3.3 from the text's start: zeros, identity ξ_a,1, all 113
parameters free, the covariances of eq. 3.38-3.39 as printed (lengths in metres)."""

from __future__ import annotations

from experiments.wki_data import D_A1, ReferenceModel
from experiments.wki_studies import _envelope_grid, _equivalent, _full_case, _full_data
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
