from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.errors import ConfigError
from tawe_engine.signals import band_power, quasi_periodic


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
