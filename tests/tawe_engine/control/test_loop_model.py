"""The linear per-DOF loop (tawe_engine/control/loop_model.py) and the shaped feedback's check."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tawe_engine.control.controllers import ControllerConfig, TrackingController
from tawe_engine.control.feedback_shaping import FeedbackShapingConfig
from tawe_engine.control.loop_model import BmflcTerm, DofLoop, analyse, check_shaped_feedback, closed_loop, dof_loops
from tawe_engine.errors import ConfigError
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams
from tawe_engine.pipeline import DEFAULT_IORAC, PipelineConfig

SHAPED = FeedbackShapingConfig(250.0, 0.421, 4.79, 1.36, 17.28)
SHAPED_KEYS = {"fb_gain": 0.421, "fb_peak_hz": 4.79, "fb_peak_q": 1.36, "fb_peak_gain_db": 17.28}


def test_a_plain_damper_has_the_textbook_margins() -> None:
    """No user, no stiffness, a near-ideal ẏ: the loop D/(M s) crosses over near D/(2π M) with
    ~90° of phase margin less the sampling's."""
    loop = DofLoop(inertia=0.0064, damping=0.0, feedback=0.1, k_eps=1e-9)
    r = analyse(loop, 250.0, "difference", 120.0, n=6000)
    assert abs(r["crossover_hz"] - 0.1 / (2 * math.pi * 0.0064)) < 0.5  # 2.5 Hz
    assert 80.0 < r["phase_margin_deg"] < 92.0
    assert r["stable"]


def test_the_text_feedback_has_thin_margins_the_observer_wide_ones_and_the_shaping_its_trade() -> None:
    """The numbers docs/control.md quotes (published device, neutral pose, the nominal user)."""
    wfe = dof_loops(TaweParams(), WristModel("frtw"), DEFAULT_IORAC)[0]
    assert 0.006 < wfe.inertia < 0.007 and 0.7 < wfe.feedback < 0.8
    text = analyse(wfe, 250.0, "difference", 20.0, sigma_y=2.24e-3)
    assert 25.0 < text["phase_margin_deg"] < 36.0 and 2.5 < text["gain_margin_db"] < 4.5
    assert text["max_abs_S"] > 3.0 and 15.0 < text["f_max_abs_S_hz"] < 21.0
    assert text["abs_S"]["5.8"] < 0.36  # ~88 % of the tremor power at 5.8 Hz
    obs = analyse(wfe, 250.0, "observer", 20.0, sigma_y=2.24e-3)
    assert obs["phase_margin_deg"] > 90.0 and obs["gain_margin_db"] > 15.0 and obs["max_abs_S"] < 1.35
    assert obs["abs_S"]["5.8"] > text["abs_S"]["5.8"] and obs["u_noise_rms_above_15hz_nm"] > text["u_noise_rms_above_15hz_nm"]
    shaped = analyse(wfe, 250.0, "difference", 20.0, SHAPED, sigma_y=2.24e-3)
    # a third of the noise torque, more margin, more suppression in the band ... and more |S| above it
    assert shaped["u_noise_rms_above_15hz_nm"] < text["u_noise_rms_above_15hz_nm"] / 3
    assert shaped["gain_margin_db"] > 6.0 and shaped["max_abs_S"] < 2.5
    assert shaped["abs_S"]["3.5"] < text["abs_S"]["3.5"] and shaped["abs_S"]["5.8"] < 0.26
    assert shaped["abs_S"]["12"] > 2.0  # 12 Hz tremor amplified: the Bode integral's price


def test_the_bmflc_is_a_bank_of_resonators() -> None:
    """The controller's BMFLC torque equals the linear form the loop model uses,
    u_g,n = −hΓ Σ_{m<n} cos(ω(n − m)h − φ) χ_m, for an arbitrary χ sequence."""
    from tawe_engine.control.tawe_model import TaweControlModel

    freqs = (3.0, 4.5, 6.0)
    cfg = ControllerConfig(
        kind="pd", bmflc_freqs_hz=freqs, bmflc_phase_inertia=(0.0064, 0.0072), gamma_inv_bmflc=2.0, gamma_inv=(0.0,) * 10
    )
    ctl = TrackingController(cfg, 10)
    phase = ctl.bmflc_phase
    assert phase is not None and phase.shape == (2, 3)
    model = TaweControlModel()
    rng = np.random.default_rng(3)
    h, n_steps, N = 1 / 250.0, 400, len(freqs)
    w = 2 * np.pi * np.array(freqs)
    chis, u_g = [], []
    for k in range(n_steps):
        t = k * h
        a = ctl.p_hat[10:]  # [sin ×N, cos ×N] per DOF, before this step's update
        u_g.append(
            [
                float(np.sum(a[i * 2 * N : i * 2 * N + N] * np.sin(w * t) + a[i * 2 * N + N : (i + 1) * 2 * N] * np.cos(w * t)))
                for i in range(2)
            ]
        )
        y, yd = rng.normal(0, 0.05, 2), rng.normal(0, 0.3, 2)
        model.update(y, yd)
        z = np.zeros(2)
        ctl.step(t, y, yd, z, z, z, model)
        chis.append(ctl.last["chi"].copy())
    chi = np.array(chis)
    for i in range(2):
        lti = [
            -h * 2.0 * sum(np.cos(w[j] * (n - m) * h - phase[i, j]) * chi[m, i] for m in range(n) for j in range(N))
            for n in range(60)
        ]
        np.testing.assert_allclose(np.array(u_g)[:60, i], lti, rtol=1e-9, atol=1e-12)
    # ... and the loop model's resonator realization is that convolution
    loop = DofLoop(0.0064, 0.1, 0.0, 4.0)
    A, B, C, D = closed_loop(loop, 250.0, bmflc=BmflcTerm(freqs, (2.0,) * N, tuple(phase[0])), feedback_on=False)
    # drive χ through the measurement-noise input with the plant frozen out: χ = ẏ_f + K_ε n, so
    # compare the model's u against the convolution of its own χ output
    x = np.zeros(A.shape[0])
    us, cs = [], []
    for _ in range(80):
        inp = np.array([0.0, rng.normal(0, 0.01)])
        out = C @ x + D @ inp
        us.append(out[1])
        cs.append(out[2])
        x = A @ x + B @ inp
    conv = [
        -h * 2.0 * sum(np.cos(w[j] * (n - m) * h - phase[0, j]) * cs[m] for m in range(n) for j in range(N)) for n in range(80)
    ]
    np.testing.assert_allclose(us, conv, rtol=1e-9, atol=1e-14)


def test_the_pipeline_refuses_a_shaping_that_leaves_no_margin() -> None:
    ok = replace(DEFAULT_IORAC, **SHAPED_KEYS)
    assert PipelineConfig(controller_kind="iorac", control=ok).control.fb_gain == 0.421
    for peak_hz, why in ((7.0, "gain margin of 2.1 dB"), (8.0, "unstable")):
        bad = replace(DEFAULT_IORAC, **{**SHAPED_KEYS, "fb_peak_hz": peak_hz})
        with pytest.raises(ConfigError, match=why) as err:
            PipelineConfig(controller_kind="iorac", control=bad)
        assert err.value.field == "controller.fb_peak_gain_db"
    # not checked where there is no feedback to shape
    PipelineConfig(controller_kind="off", control=replace(DEFAULT_IORAC, **{**SHAPED_KEYS, "fb_peak_hz": 8.0}))
    # the text's own loop passes the same check (3.4 dB)
    check_shaped_feedback(TaweParams(), WristModel("frtw"), replace(DEFAULT_IORAC, fb_gain=1.0001), "difference", 20.0)
