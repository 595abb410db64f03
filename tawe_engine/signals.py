"""Signal synthesis and metrics shared by simulations and studies.

* :func:`quasi_periodic` — sums of harmonics with random coefficients (the published
  ``genFreqTraj``, parameter sheet §C.4), seeded;
* :func:`band_power` — power of a signal in a frequency band (tremor band 3-12 Hz by default),
  from the one-sided periodogram of the mean-removed, Hann-windowed signal;
* :func:`welch_psd`, :func:`median_psd`, :func:`band_rms` — Welch's averaged periodogram and
  what the control-quality keys of ``tawe sim`` read from it (docs/cli.md: the broadband floor
  between tremor peaks, the actuation's high-frequency content).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = [
    "TREMOR_BAND_HZ",
    "QuasiPeriodic",
    "band_power",
    "band_rms",
    "median_psd",
    "peak_frequency",
    "quasi_periodic",
    "welch_psd",
    "windowed_band_power",
]

Array = NDArray[np.float64]
TREMOR_BAND_HZ = (3.0, 12.0)


class QuasiPeriodic:
    """y_j(t) = Σ_k a_jk sin(2π f_jk t) + b_jk cos(2π f_jk t), shapes (rows, K)."""

    def __init__(self, freq_hz: Array, a: Array, b: Array):
        self.freq_hz = np.asarray(freq_hz, dtype=float)
        self.a = np.asarray(a, dtype=float)
        self.b = np.asarray(b, dtype=float)
        if not (self.freq_hz.shape == self.a.shape == self.b.shape) or self.freq_hz.ndim != 2:
            raise ConfigError("freq_hz, a and b must share one (rows, K) shape", field="quasi_periodic")

    def __call__(self, t: Array | float) -> Array:
        """y at times t: (rows,) for scalar t, (rows, n) for an array."""
        tt = np.asarray(t, dtype=float)
        ph = 2.0 * np.pi * self.freq_hz[..., None] * tt.reshape(1, 1, -1)
        y = np.sum(self.a[..., None] * np.sin(ph) + self.b[..., None] * np.cos(ph), axis=1)
        return np.asarray(y[:, 0] if tt.ndim == 0 else y, dtype=np.float64)

    def derivatives(self, t: float) -> tuple[Array, Array, Array]:
        """(y, ẏ, ÿ) at a scalar time t, each (rows,), from the analytic derivatives."""
        w = 2.0 * np.pi * self.freq_hz
        s, c = np.sin(w * t), np.cos(w * t)
        y = np.sum(self.a * s + self.b * c, axis=1)
        yd = np.sum(w * (self.a * c - self.b * s), axis=1)
        ydd = np.sum(-w * w * (self.a * s + self.b * c), axis=1)
        return np.asarray(y), np.asarray(yd), np.asarray(ydd)

    @property
    def peak_bound(self) -> Array:
        """Σ_k √(a²+b²) per row: no sample of y can exceed it in magnitude."""
        return np.asarray(np.sum(np.hypot(self.a, self.b), axis=1), dtype=np.float64)


def quasi_periodic(
    rng: np.random.Generator, freq_hz: list[list[float]] | Array, amplitude: Array | list[float], *, normalize_peak: bool = True
) -> QuasiPeriodic:
    """Random harmonic sum with a_k, b_k ~ U(−A/2, A/2) per frequency (genFreqTraj).

    With ``normalize_peak`` the coefficients are scaled so that the peak bound of each row is
    exactly ``amplitude``: the signal never leaves ±amplitude (used for range-of-motion safety).
    Rows may have different numbers of frequencies (shorter rows are padded with zero terms).
    """
    rows = [np.atleast_1d(np.asarray(f, dtype=float)) for f in freq_hz]
    amp = np.broadcast_to(np.asarray(amplitude, dtype=float), (len(rows),))
    K = max(len(r) for r in rows)
    f = np.zeros((len(rows), K))
    a = np.zeros((len(rows), K))
    b = np.zeros((len(rows), K))
    for j, r in enumerate(rows):
        n = len(r)
        f[j, :n] = r
        a[j, :n] = rng.uniform(-amp[j] / 2.0, amp[j] / 2.0, n)
        b[j, :n] = rng.uniform(-amp[j] / 2.0, amp[j] / 2.0, n)
        if normalize_peak:
            bound = np.sum(np.hypot(a[j, :n], b[j, :n]))
            if bound > 0.0:
                a[j, :n] *= amp[j] / bound
                b[j, :n] *= amp[j] / bound
    return QuasiPeriodic(f, a, b)


def band_power(x: Array, fs: float, band: tuple[float, float] = TREMOR_BAND_HZ) -> float:
    """Power (mean square, units²) of x in ``band`` (Hz), from a Hann-windowed periodogram.

    The window's power loss is compensated, so a sinusoid of amplitude A inside the band
    gives ≈ A²/2. x: (n,) sampled at fs (Hz).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 8:
        raise ConfigError("need a 1-D signal of at least 8 samples", field="band_power")
    n = x.size
    w = np.hanning(n)
    X = np.fft.rfft((x - x.mean()) * w)
    psd = (np.abs(X) ** 2) / (np.sum(w**2) * fs)  # one-sided density, units²/Hz
    psd[1:-1] *= 2.0
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    sel = (freqs >= band[0]) & (freqs <= band[1])
    return float(np.sum(psd[sel]) * (fs / n))


def welch_psd(x: Array, fs: float, segment_s: float = 4.0) -> tuple[Array, Array]:
    """One-sided PSD of x (n,) by Welch's method: periodic-Hann segments of ``segment_s`` (at most
    the signal's length), half overlapping, each mean-removed, their periodograms averaged.
    Returns (f (m,) Hz, psd (m,) units²/Hz); its integral over f is the signal's variance.

    With K segments x_k (nper,) and window w: P(f) = c · mean_k |FFT(w · (x_k − mean x_k))|² /
    (fs · Σ w²), c = 2 but at DC and, for an even nper, at Nyquist (scipy.signal.welch with these
    options, to rounding: tests/tawe_engine/test_signals.py; written here because importing
    scipy.signal costs ~1.3 s of CPU in every process that computes a metric)."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 16:
        raise ConfigError("need a 1-D signal of at least 16 samples", field="welch_psd")
    nper = int(min(x.size, max(16, round(segment_s * fs))))
    step = nper - nper // 2
    starts = np.arange(0, x.size - nper + 1, step)
    segs = x[starts[:, None] + np.arange(nper)[None, :]]  # (K, nper)
    segs = segs - segs.mean(axis=1, keepdims=True)
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(nper) / nper)  # periodic Hann
    spec = np.fft.rfft(segs * w, axis=1)
    p = (spec.real**2 + spec.imag**2).mean(axis=0) / (fs * np.sum(w * w))
    p[1 : None if nper % 2 else -1] *= 2.0
    return np.asarray(np.fft.rfftfreq(nper, 1.0 / fs), dtype=np.float64), np.asarray(p, dtype=np.float64)


def median_psd(
    x: Array, fs: float, band: tuple[float, float], exclude: list[tuple[float, float]] | None = None, segment_s: float = 4.0
) -> float:
    """The median of x's Welch PSD over ``band`` (Hz), leaving out the bins inside any of the
    ``exclude`` ranges (Hz): a broadband floor that tremor peaks do not move. units²/Hz."""
    f, p = welch_psd(x, fs, segment_s)
    keep = (f >= band[0]) & (f <= band[1])
    for lo, hi in exclude or []:
        keep &= ~((f >= lo) & (f <= hi))
    if not np.any(keep):
        raise ConfigError("no frequency bin left in the band", field="median_psd")
    return float(np.median(p[keep]))


def band_rms(x: Array, fs: float, band: tuple[float, float], segment_s: float = 4.0) -> float:
    """RMS of x's content in ``band`` (Hz): the square root of its Welch PSD integrated there."""
    f, p = welch_psd(x, fs, segment_s)
    keep = (f >= band[0]) & (f <= band[1])
    df = float(f[1] - f[0]) if f.size > 1 else fs
    return float(np.sqrt(np.sum(p[keep]) * df))


def peak_frequency(x: Array, fs: float, band: tuple[float, float] = TREMOR_BAND_HZ) -> float:
    """The frequency (Hz) of the largest Hann-windowed periodogram bin of x (n,) within ``band``
    (mean removed; resolution fs / n)."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 8:
        raise ConfigError("need a 1-D signal of at least 8 samples", field="peak_frequency")
    f = np.fft.rfftfreq(x.size, 1.0 / fs)
    X = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size)))
    sel = (f >= band[0]) & (f <= band[1])
    if not np.any(sel):
        raise ConfigError(f"no frequency bin in {band} Hz at this length", field="peak_frequency")
    return float(f[sel][np.argmax(X[sel])])


def windowed_band_power(x: Array, fs: float, window_s: float, band: tuple[float, float] = TREMOR_BAND_HZ) -> tuple[Array, Array]:
    """:func:`band_power` of each column of x (n, k) over consecutive, non-overlapping windows of
    ``window_s``; windows holding a non-finite value give NaN. Returns (the windows' centre
    sample index (m,), power (m, k)); a trailing part shorter than a window is left out."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise ConfigError("need samples as rows (n, k)", field="windowed_band_power")
    w = round(window_s * fs)
    if w < 8:
        raise ConfigError("the window must hold at least 8 samples", field="window_s")
    m = x.shape[0] // w
    centre = np.arange(m) * w + w / 2.0
    power = np.full((m, x.shape[1]), np.nan)
    for i in range(m):
        seg = x[i * w : (i + 1) * w]
        for j in range(x.shape[1]):
            if np.all(np.isfinite(seg[:, j])):
                power[i, j] = band_power(seg[:, j], fs, band)
    return centre, power


def synth_tremor_signal(
    rng: np.random.Generator,
    *,
    duration_s: float = 30.0,
    fs: float = 100.0,
    vol_band_hz: tuple[float, float] = (0.1, 0.2),
    tremor_band_hz: tuple[float, float] = (3.0, 6.0),
    n_vol: int = 5,
    n_tremor: int = 5,
    tremor_ratio: float = 0.4,
    jumps: int = 0,
    noise_std: float = 0.0,
    amplitude: float = 0.5,
) -> tuple[Array, Array, Array]:
    """Synthesized tremor movement (sec. 5.1): voluntary harmonics in ``vol_band_hz`` plus tremor
    harmonics in ``tremor_band_hz`` (random frequencies, amplitudes and phases; the tremor's
    peak is ``tremor_ratio`` of the voluntary peak), optional discrete jumps and white noise, the
    sum normalized so that its largest excursion equals ``amplitude``.

    Returns (μ, voluntary, tremor), each (n,).
    """
    n = round(duration_s * fs)
    t = np.arange(n) / fs
    fv = rng.uniform(*vol_band_hz, n_vol)
    ft = rng.uniform(*tremor_band_hz, n_tremor)
    vol = quasi_periodic(rng, [list(fv)], [1.0])(t)[0]
    tre = quasi_periodic(rng, [list(ft)], [tremor_ratio])(t)[0]
    if jumps:
        for tj in rng.uniform(0.2 * duration_s, 0.9 * duration_s, jumps):
            vol = vol + rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.6) * (t >= tj)
    mu = vol + tre
    if noise_std > 0.0:
        mu = mu + rng.normal(0.0, noise_std, n)
    scale = amplitude / np.max(np.abs(mu))
    return mu * scale, vol * scale, tre * scale


def vme_metrics(
    est: Array, ref: Array, fs: float, *, start_s: float = 5.0, window_s: float = 20.0, max_lag_s: float = 0.5
) -> dict[str, float]:
    """Scores of sec. 5.3 against the zero-phase reference over [start_s, start_s + window_s]:
    ∫e² dt, ∫ė² dt (ė by first differences) and the delay (s) maximizing the cross-correlation
    of the estimate with the reference (positive: the estimate lags)."""
    i0 = round(start_s * fs)
    i1 = min(est.size, i0 + round(window_s * fs))
    e = est[i0:i1] - ref[i0:i1]
    ie2 = float(np.sum(e**2) / fs)
    ide2 = float(np.sum((np.diff(e) * fs) ** 2) / fs)
    L = round(max_lag_s * fs)
    lags = np.arange(-min(L, i0), min(L, est.size - i1) + 1)
    seg = ref[i0:i1]
    # Pearson correlation of the reference window with the estimate shifted by each lag
    xc = np.array([np.corrcoef(est[i0 + k : i1 + k], seg)[0, 1] for k in lags])
    return {"ie2": ie2, "ide2": ide2, "delay_s": float(lags[int(np.argmax(xc))] / fs)}
