from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.errors import ConfigError
from tawe_engine.signals import (
    band_power,
    band_rms,
    median_psd,
    peak_frequency,
    quasi_periodic,
    welch_psd,
    windowed_band_power,
)


def test_band_power_of_a_sinusoid() -> None:
    fs = 250.0
    t = np.arange(0, 20, 1 / fs)
    x = 0.02 * np.sin(2 * np.pi * 5.0 * t) + 0.5 * np.sin(2 * np.pi * 0.3 * t)
    assert band_power(x, fs) == pytest.approx(0.02**2 / 2, rel=0.02)
    assert band_power(0.5 * np.sin(2 * np.pi * 0.3 * t), fs) < 1e-7
    with pytest.raises(ConfigError):
        band_power(np.zeros(3), fs)


def test_quasi_periodic_is_seeded_and_bounded() -> None:
    a = quasi_periodic(np.random.default_rng(4), [[0.2, 0.3], [0.25]], [0.4, 0.2])
    b = quasi_periodic(np.random.default_rng(4), [[0.2, 0.3], [0.25]], [0.4, 0.2])
    t = np.linspace(0, 100, 20001)
    ya = a(t)
    np.testing.assert_array_equal(ya, b(t))
    np.testing.assert_allclose(a.peak_bound, [0.4, 0.2])
    assert np.max(np.abs(ya[0])) <= 0.4 + 1e-12 and np.max(np.abs(ya[1])) <= 0.2 + 1e-12


def test_windowed_band_power_follows_a_tremor_that_stops() -> None:
    fs = 250.0
    t = np.arange(int(6 * fs)) / fs
    tremor = np.where(t < 3.0, 0.02 * np.sin(2 * np.pi * 5.0 * t), 0.0)  # 5 Hz, 0.02 rad, for 3 s
    slow = 0.3 * np.sin(2 * np.pi * 0.2 * t)  # voluntary motion, outside the band
    x = np.column_stack([tremor + slow, slow])
    x[-10, 1] = np.nan
    centre, p = windowed_band_power(x, fs, 1.0)
    assert centre.tolist() == [125.0, 375.0, 625.0, 875.0, 1125.0, 1375.0]
    # A²/2 while the tremor lasts (a 1 s window lets ~7 % of the slow motion leak into the band)
    np.testing.assert_allclose(p[:3, 0], 0.02**2 / 2, rtol=0.1)
    floor = 0.05 * 0.02**2 / 2  # leakage only, after the tremor stopped and on the tremor-free DOF
    assert np.all(p[3:, 0] < floor) and np.all(p[:5, 1] < floor)
    assert np.isnan(p[5, 1])  # the window with a NaN sample


def test_welch_psd_integrates_to_the_variance_and_the_floor_ignores_the_peaks() -> None:
    fs, sigma = 250.0, 0.01
    rng = np.random.default_rng(5)
    t = np.arange(0, 60.0, 1 / fs)
    noise = sigma * rng.standard_normal(t.size)
    f, p = welch_psd(noise, fs)
    assert np.sum(p) * (f[1] - f[0]) == pytest.approx(sigma**2, rel=0.05)
    white = 2 * sigma**2 / fs  # one-sided density of white noise
    tremor = 0.2 * np.sin(2 * np.pi * 8.0 * t)  # a peak 400 times the floor's power, inside the band
    assert median_psd(noise, fs, (6.5, 20.0)) == pytest.approx(white, rel=0.1)
    assert median_psd(noise + tremor, fs, (6.5, 20.0), [(7.7, 8.3)]) == pytest.approx(white, rel=0.1)
    # the RMS of what lies above 15 Hz: a 20 Hz sine counts, a 5 Hz one does not
    assert band_rms(0.3 * np.sin(2 * np.pi * 20.0 * t), fs, (15.0, fs / 2)) == pytest.approx(0.3 / np.sqrt(2), rel=0.02)
    assert band_rms(0.3 * np.sin(2 * np.pi * 5.0 * t), fs, (15.0, fs / 2)) < 1e-3


@pytest.mark.parametrize(
    ("n", "fs", "segment_s"), [(1000, 250.0, 4.0), (5001, 250.0, 4.0), (777, 100.0, 2.0), (64, 1000.0, 1.0), (1003, 250.0, 1.0)]
)
def test_welch_psd_equals_scipy(n: int, fs: float, segment_s: float) -> None:
    """Our Welch estimate is scipy.signal.welch's with the same options (periodic Hann, half
    overlap, constant detrend, density), to rounding: an even and an odd segment length, a
    segment as long as the signal, a signal that leaves a partial segment out."""
    from scipy.signal import welch

    rng = np.random.default_rng(n)
    x = rng.normal(size=n) + np.sin(0.3 * np.arange(n)) + 3.0
    nper = int(min(n, max(16, round(segment_s * fs))))
    f0, p0 = welch(x, fs=fs, window="hann", nperseg=nper, noverlap=nper // 2, detrend="constant", scaling="density")
    f, p = welch_psd(x, fs, segment_s)
    assert np.array_equal(f, f0)
    np.testing.assert_allclose(p, p0, rtol=1e-12, atol=0.0)


def test_peak_frequency_finds_the_largest_component_in_the_band() -> None:
    fs = 250.0
    t = np.arange(2000) / fs  # 8 s: 0.125 Hz bins
    rng = np.random.default_rng(4)
    x = 0.4 * np.sin(2 * np.pi * 0.3 * t) + 2e-3 * np.sin(2 * np.pi * 5.25 * t) + 1e-3 * np.sin(2 * np.pi * 8.5 * t)
    x += rng.normal(0.0, 1e-4, t.size)
    assert peak_frequency(x, fs) == 5.25  # the voluntary 0.3 Hz is outside the band, however large
    assert peak_frequency(x, fs, (7.0, 12.0)) == 8.5
    assert peak_frequency(x[:500], fs) == 5.0  # 2 s: 0.5 Hz bins, the nearest
    with pytest.raises(ConfigError):
        peak_frequency(x[:4], fs)
