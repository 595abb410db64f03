"""The benchmarks' baselines compute what the fast forms compute: `tawe bench vme`'s direct-solve
SVR gives the recursive SVR-VME's estimates, so its speed-up compares two ways to one result."""

from __future__ import annotations

import numpy as np

from benchmarks.components import DirectSVR
from tawe_engine.estimation.svr_vme import SVRVME, SVRVMEConfig
from tawe_engine.signals import synth_tremor_signal


def test_the_direct_baseline_gives_the_recursive_estimates() -> None:
    cfg = SVRVMEConfig(m_vol=60, m_lag=20, m_future=5)  # small: the window slides many times here
    mu, _, _ = synth_tremor_signal(np.random.default_rng(2), duration_s=12.0)
    fast, direct = SVRVME(cfg), DirectSVR(cfg)
    a = np.array([fast.step(m) for m in mu])
    b = np.array([direct.step(m) for m in mu])
    assert np.max(np.abs(a)) > 0.05  # a real estimate, not zeros
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * np.max(np.abs(a)) + 1e-12)
