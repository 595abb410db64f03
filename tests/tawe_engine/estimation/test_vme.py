"""Voluntary movement estimation (ch. 5): IIR, KF-BMFLC, SVR-VME."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.errors import ConfigError
from tawe_engine.estimation.bmflc import KFBMFLC, BMFLCConfig
from tawe_engine.estimation.lowpass import CausalLowPass, LowPassConfig, butterworth, steady_state, zero_phase_lowpass
from tawe_engine.estimation.svr_vme import SVRVME, SVRVMEConfig
from tawe_engine.estimation.vme import make_vme
from tawe_engine.signals import synth_tremor_signal, vme_metrics


def _signal(seed: int = 0, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    mu, vol, _ = synth_tremor_signal(np.random.default_rng(seed), **kw)  # type: ignore[arg-type]
    return mu, vol


@pytest.mark.cross_cpu
def test_causal_lowpass_equals_scipy() -> None:
    from scipy.signal import lfilter, lfilter_zi  # ~1.5 s to import: in the tests that use it, not at collection

    mu, _ = _signal()
    f = CausalLowPass(LowPassConfig())
    ours = np.array([f.step(m)[0] for m in mu])
    b, a = LowPassConfig().coefficients()
    ref = lfilter(b, a, mu, zi=lfilter_zi(b, a) * mu[0])[0]
    np.testing.assert_allclose(ours, ref, atol=1e-12)


@pytest.mark.parametrize("order", range(1, 9))
def test_butterworth_design_and_its_rest_state_equal_scipy(order: int) -> None:
    """Our design follows scipy.signal.butter's steps (the engine no longer imports scipy.signal):
    the same coefficients and the same resting state as lfilter_zi, to the bit, from a cutoff
    near DC to one near Nyquist (unit gain at DC); out-of-range cutoffs are refused."""
    from scipy.signal import butter, lfilter_zi

    for wn in (0.001, 0.012, 0.03, 0.2, 0.5, 0.9, 0.999):
        b, a = butterworth(order, wn)
        b0, a0 = butter(order, wn)
        assert np.array_equal(b, b0) and np.array_equal(a, a0), (order, wn)
        assert np.array_equal(steady_state(b, a), lfilter_zi(b0, a0)), (order, wn)
        if wn >= 0.2:  # below, Σa is a difference of O(1) terms far smaller than them
            assert np.sum(b) / np.sum(a) == pytest.approx(1.0, rel=1e-9)  # unit gain at DC
    for wn in (0.0, 1.0, -0.1):
        with pytest.raises(ConfigError):
            butterworth(order, wn)


def test_synthesis_and_metrics() -> None:
    mu, _ = _signal(duration_s=30.0)
    assert mu.shape == (3000,) and np.max(np.abs(mu)) == pytest.approx(0.5)
    ref = zero_phase_lowpass(mu)
    # the zero-phase reference tracks the voluntary part closely and without delay
    lagged = np.concatenate([np.full(7, ref[0]), ref[:-7]])
    m = vme_metrics(lagged, ref, 100.0)
    assert m["delay_s"] == pytest.approx(0.07)
    assert vme_metrics(ref, ref, 100.0)["ie2"] == 0.0


def _predictions(v: SVRVME, th: np.ndarray, b: float) -> float:
    cfg = v.config
    ch = v._ch[0]
    F = ch.feats[ch.active]
    x = ch.hist[: cfg.m_lag + 1]
    return float(np.exp(-np.sum((F - x) ** 2, axis=1) / cfg.c_k**2) @ th + b)


@pytest.mark.cross_cpu
@pytest.mark.parametrize("c_q,c_k,check_theta", [(1e-5, 64.0, False), (1e-4, 2.0, False), (1e-2, 1.0, True), (1e3, 0.1, True)])
def test_recursive_inverse_equals_direct_solve(c_q: float, c_k: float, check_theta: bool) -> None:
    """The estimate equals the direct solve to 1e-8 (relative) over partly filled, full and
    sliding windows. With c_Q = 1e-4 the kernel system has cond ≈ 1e6, so its dual coefficients θ
    are themselves only determined to ~1e-7; there we compare the estimates only."""
    mu, _ = _signal(1)
    v = SVRVME(SVRVMEConfig(c_q=c_q, c_k=c_k))
    for k, m in enumerate(mu[:2500]):
        v.step(m)
        if k in (300, 700, 1499, 2499):
            th_r, b_r = v.recursive_solution()
            th_d, b_d = v.direct_solution()
            p_r, p_d = _predictions(v, th_r, b_r), _predictions(v, th_d, b_d)
            assert abs(p_r - p_d) <= 1e-8 * max(abs(p_d), 1e-2)
            if check_theta:
                scale = max(np.max(np.abs(th_d)), abs(b_d), 1e-12)
                assert np.max(np.abs(th_r - th_d)) / scale < 1e-8
    assert v.refreshes == 0


@pytest.mark.cross_cpu
def test_svr_estimate_is_the_model_prediction() -> None:
    mu, _ = _signal(2)
    v = SVRVME(SVRVMEConfig(c_q=1e-4, c_k=2.0))
    for m in mu[:1000]:
        s = v.step(m)
    th, b = v.direct_solution()
    assert s == pytest.approx(_predictions(v, th, b), rel=1e-8)
    assert 1.0 < v.condition_number() < 1e12


def test_estimators_remove_tremor_and_are_scored() -> None:
    mu, _ = _signal(3)
    ref = zero_phase_lowpass(mu)
    scores = {}
    for kind in ("iir", "bmflc", "default"):
        v = make_vme(kind)
        est = np.array([v.step(m) for m in mu])
        scores[kind] = vme_metrics(est, ref, 100.0)
    raw = vme_metrics(mu, ref, 100.0)
    for kind, s in scores.items():
        assert s["ide2"] < 0.05 * raw["ide2"], kind  # the tremor's high-frequency content is gone
    assert scores["bmflc"]["delay_s"] < scores["iir"]["delay_s"]
    assert scores["default"]["delay_s"] < scores["iir"]["delay_s"]


@pytest.mark.cross_cpu
def test_bmflc_cancels_an_in_band_tremor() -> None:
    fs = 100.0
    t = np.arange(3000) / fs
    mu = 0.3 * np.sin(2 * np.pi * 0.15 * t) + 0.1 * np.sin(2 * np.pi * 4.37 * t + 0.4)
    v = KFBMFLC(BMFLCConfig(fs=fs))
    est = np.array([v.step(m) for m in mu])
    tail = slice(1000, 3000)
    from tawe_engine.signals import band_power

    p_in = band_power(0.1 * np.sin(2 * np.pi * 4.37 * t[tail] + 0.4), fs, (3.0, 6.0))
    p_out = band_power(est[tail], fs, (3.0, 6.0))
    assert p_out < 0.01 * p_in  # > 99 % of the in-band tremor power removed


@pytest.mark.parametrize("kind", ["iir", "bmflc", "default"])
def test_nan_holds_and_recovers(kind: str) -> None:
    mu, _ = _signal(4)
    v = make_vme(kind, n_channels=2)
    out = []
    for k in range(2000):
        x = np.array([mu[k], -mu[k]])
        if 1000 <= k < 1010:
            x[1] = np.nan
        y = v.step(x)
        out.append(y)
        if 1000 <= k < 1010:
            assert v.flag
            np.testing.assert_array_equal(y[1], out[999][1])
    assert not v.flag
    out_a = np.array(out)
    assert np.all(np.isfinite(out_a))
    # recovered: late estimates follow the reference again
    ref = zero_phase_lowpass(-mu[:2000])
    assert np.sqrt(np.mean((out_a[1600:, 1] - ref[1600:]) ** 2)) < 0.05


def test_bad_config_and_shape() -> None:
    with pytest.raises(ConfigError, match=r"vme\.kind"):
        make_vme("magic")
    with pytest.raises(ConfigError, match=r"svr\.c_q"):
        SVRVMEConfig(c_q=-1.0)
    with pytest.raises(ConfigError, match=r"bmflc\.band"):
        BMFLCConfig(band_lo_hz=10.0, band_hi_hz=5.0)
    with pytest.raises(ConfigError, match=r"vme\.step"):
        make_vme("svr", n_channels=2).step(1.0)


@pytest.mark.parametrize("kind", ["default", "svr", "bmflc"])
def test_engine_rate_two_channels(kind: str) -> None:
    """make_vme rescales windows to 250 Hz: the same signal at 250 Hz is estimated as well."""
    fs = 250.0
    rng = np.random.default_rng(9)
    mu, _, _ = synth_tremor_signal(rng, fs=fs)
    mu2 = np.stack([mu, 0.5 * mu[::-1]], axis=1)
    v = make_vme(kind, fs=fs, n_channels=2)
    est = np.array([v.step(x) for x in mu2])
    assert est.shape == mu2.shape
    cfg = LowPassConfig(fs=fs)
    iir = make_vme("iir", fs=fs, n_channels=2)
    est_iir = np.array([iir.step(x) for x in mu2])
    for c in range(2):
        ref = zero_phase_lowpass(mu2[:, c], cfg)
        m = vme_metrics(est[:, c], ref, fs)
        m_iir = vme_metrics(est_iir[:, c], ref, fs)
        assert m["ie2"] < 0.5 * m_iir["ie2"]
        assert m["delay_s"] < 0.5 * m_iir["delay_s"]
