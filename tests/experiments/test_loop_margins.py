"""`tawe experiment loop-margins`: the linear per-DOF loop (experiments.loop_margins)."""

from __future__ import annotations

import math

from experiments.loop_margins import loop_model, margins


def test_a_plain_damper_has_the_textbook_margins() -> None:
    """With no user PID, no stiffness and an ideal (one-cycle difference, very wide filter) ẏ,
    the loop D/(M s) crosses over near D/(2π M) with ~90° of phase margin minus the sampling's."""
    m = {"M": 0.0064, "b": 0.0, "kp": 0.0, "ki": 1e-9, "kd": 0.0, "D": 0.1, "K_eps": 1e-9, "sigma_y": 1e-3}
    r = margins(m, "difference", 120.0, n=6000)
    assert abs(r["crossover_hz"] - 0.1 / (2 * math.pi * 0.0064)) < 0.5  # 2.5 Hz
    assert 80.0 < r["phase_margin_deg"] < 92.0


def test_the_shipped_feedback_has_thin_margins_and_the_observer_wide_ones() -> None:
    """The numbers docs/control.md quotes (published device, neutral pose): the filtered
    difference at 20 Hz leaves ~30° and ~3.4 dB on WFE with |S| peaking above 3 near 18 Hz;
    the observer at 20 Hz leaves > 90° and > 15 dB with |S| below 1.35."""
    wfe = loop_model(0)
    assert 0.006 < wfe["M"] < 0.007 and 0.7 < wfe["D"] < 0.8
    shipped = margins(wfe, "difference", 20.0, n=6000)
    assert 25.0 < shipped["phase_margin_deg"] < 36.0 and 2.5 < shipped["gain_margin_db"] < 4.5
    assert shipped["max_abs_S"] > 3.0 and 15.0 < shipped["f_max_abs_S_hz"] < 21.0
    assert shipped["abs_S"]["5.8"] < 0.36  # ~88 % of the tremor power at 5.8 Hz by feedback alone
    obs = margins(wfe, "observer", 20.0, n=6000)
    assert obs["phase_margin_deg"] > 90.0 and obs["gain_margin_db"] > 15.0 and obs["max_abs_S"] < 1.35
    assert obs["abs_S"]["5.8"] > shipped["abs_S"]["5.8"]  # ... for less feedback suppression in the band
    assert obs["u_noise_rms_above_15hz_nm"] > shipped["u_noise_rms_above_15hz_nm"]
