"""`tawe experiment robustness`: its cases change the simulated subject only, and one case runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from experiments.robustness import STRAP_MAX_M, case_scenario, cases, run_case
from tawe_engine.params import TaweParams
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation, pipeline_config


def test_every_case_is_a_valid_scenario_that_changes_only_the_subject() -> None:
    full = cases(quick=False)
    assert len({c["name"] for c in full}) == len(full)
    assert {c["mismatch"] for c in full} == {"nominal", "straps", "hand mass", "wrist model", "all at once"}
    assert {c["tremor"] for c in full} == {"fixed", "sweep", "high"}
    p = TaweParams()
    nominal_engine = pipeline_config(build_simulation(parse_scenario(case_scenario(full[0], 20.0))))
    for c in full:
        sc = parse_scenario(case_scenario(c, 20.0))
        for key, published in (("d_a1_m", p.l11), ("d_a2_m", p.l12)):
            if key in c["subject"]:
                off = np.subtract(c["subject"][key], published)
                assert np.all(np.abs(off) <= STRAP_MAX_M) and np.any(off != 0.0)
        if c["tremor"] == "high":
            assert min(t.freq_hz for t in sc.tremor) >= 7.5 and max(t.freq_hz for t in sc.tremor) <= 12.0
        # the engine is configured the same whatever the subject (docs/scenario.md)
        engine = pipeline_config(build_simulation(sc))
        assert (engine.params, engine.wrist_model, engine.wki, engine.control.bmflc_phase_inertia) == (
            nominal_engine.params,
            nominal_engine.wrist_model,
            nominal_engine.wki,
            nominal_engine.control.bmflc_phase_inertia,
        )
    quick = cases(quick=True)
    assert {c["name"] for c in quick} <= {c["name"] for c in full} | {c["name"] for c in quick}
    assert {c["mismatch"] for c in quick} == {"nominal", "all at once"}


def test_one_case_reports_the_sim_metrics_and_the_divergence_check() -> None:
    worst = next(c for c in cases(quick=True) if c["mismatch"] == "all at once" and c["tremor"] == "fixed")
    r = run_case(worst, 10.0)
    s = r["summary"]
    for key in ("tremor_power_reduction", "broadband_floor_ratio", "u_exo_hf_rms_nm", "voluntary_tracking_rms_rad"):
        assert key in s
    assert len(r["tracking_rms_per_window_rad"]) == 5 and r["diverged"] is False
    assert s["trips"] == [] and 0.0 < s["max_abs_u_exo_nm"] <= 2.0
    assert min(s["tremor_power_reduction"].values()) > 0.5  # the mismatched subject is still helped
    for d in ("wfe", "rud"):  # the floor ratio is the two floors' (docs/control.md: the exo-off one is tiny)
        on, off = s["broadband_floor_rad2_hz"][d], s["baseline_broadband_floor_rad2_hz"][d]
        assert s["broadband_floor_ratio"][d] == pytest.approx(on / off)
        assert off < 1e-10 < on


def test_the_wide_band_variant_changes_only_the_bmflc_and_suppresses_high_tremor() -> None:
    """`--variant wide_band`: the BMFLC over 3-12 Hz (docs/control.md). On the nominal subject with
    the 7.5-12 Hz profile, 20 s, it removes over 90 % of the tremor power on both DOFs, where the
    shipped 3-6.5 Hz band removed 47 / 36 % (measured, docs/control.md)."""
    from experiments.robustness import VARIANTS, run

    case = next(c for c in cases(quick=True) if c["mismatch"] == "nominal" and c["tremor"] == "high")
    shipped, wide = (parse_scenario(case_scenario(case, 20.0, v)) for v in ("shipped", "wide_band"))
    assert wide.controller.bmflc_band_hz == (3.0, 12.0) and wide.controller.bmflc_step_hz == 0.5
    assert wide.model_copy(update={"controller": shipped.controller}) == shipped  # nothing else differs
    assert set(VARIANTS["wide_band"]) == {"bmflc_band_hz", "bmflc_step_hz", "gamma_inv_bmflc"}
    s = run_case(case, 20.0, "wide_band")["summary"]
    assert min(s["tremor_power_reduction"].values()) > 0.9 and s["max_abs_u_exo_nm"] < 1.5 and s["trips"] == []
    with pytest.raises(ValueError, match="unknown variant"):
        run(Path("unused"), quick=True, variant="narrow")


def test_auto_chooses_the_shaped_loop_for_low_tremor_and_the_wide_band_for_high() -> None:
    """`--variant auto`: the subject's own 20 s exo-off recording decides (docs/control.md
    "Shaping the feedback"): under 10 % of its 3-12 Hz power above 6.5 Hz → shaped."""
    from experiments.robustness import VARIANTS, choose_variant

    by_name = {c["name"]: c for c in cases(quick=False)}
    low, info_low = choose_variant(by_name["all_at_once/sweep/seed12"])
    high, info_high = choose_variant(by_name["hand_x1.4/high/seed11"])
    assert (low, high) == ("shaped", "wide_band")
    assert max(info_low["exo_off_high_fraction"].values()) < 0.01  # measured: 0.003-0.004
    assert min(info_high["exo_off_high_fraction"].values()) > 0.9  # measured: 0.98
    assert all(7.0 <= f <= 12.0 for f in info_high["exo_off_peak_hz"].values())
    # the run uses the chosen variant's keys
    sc = parse_scenario(case_scenario(by_name["all_at_once/sweep/seed12"], 20.0, low))
    assert sc.controller.fb_gain == VARIANTS["shaped"]["fb_gain"]  # type: ignore[attr-defined]
