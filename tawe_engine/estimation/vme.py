"""Voluntary movement estimation: one entry point for the estimators of ch. 5.

    vme = make_vme("default", fs=250.0, n_channels=2)   # also "svr", "bmflc", "iir"
    s = vme.step(mu)

``"iir"`` is the causal 3rd-order 1.5 Hz Butterworth, ``"bmflc"`` KF-BMFLC (eq. 5.4) and
``"svr"`` SVR-VME (eq. 5.5-5.26), both with the parameters tuned by ``tawe experiment vme-tune``;
``"default"`` is the one the engine uses (see docs/vme.md for how it was chosen). The text's
own values remain available as ``SVRVMEConfig()``. Window lengths given in samples at 100 Hz
are rescaled to the requested rate so that they span the same time.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError
from tawe_engine.estimation.bmflc import KFBMFLC, BMFLCConfig
from tawe_engine.estimation.lowpass import CausalLowPass, LowPassConfig
from tawe_engine.estimation.svr_vme import SVRVME, SVRVMEConfig

__all__ = [
    "DEFAULT_BMFLC",
    "DEFAULT_SVR",
    "IIRVME",
    "KFBMFLC",
    "SVRVME",
    "BMFLCConfig",
    "SVRVMEConfig",
    "VoluntaryEstimator",
    "make_vme",
]

Array = NDArray[np.float64]

# Tuned by `tawe experiment vme-tune` on 10 training signals disjoint from the 49 evaluation
# trials (docs/vme.md); both at 100 Hz, rescaled in time by make_vme for other rates. The text's
# own SVR values (c_Q = 1e3, c_K = 0.1, m_future = 10) over-regularize and under-predict.
DEFAULT_SVR = SVRVMEConfig(c_q=1e-5, c_k=64.0, m_lag=50, m_future=20)
DEFAULT_BMFLC = BMFLCConfig(q_p=1e-4, q_sdot=0.1)


class VoluntaryEstimator(Protocol):
    """What the engine needs from a VME: one sample in, one estimate out (same shape)."""

    flag: bool

    def step(self, mu: Array | float) -> Array | float: ...


class IIRVME:
    """The causal low-pass as a voluntary-movement estimator (the delay-bound baseline)."""

    def __init__(self, fs: float = 100.0, n_channels: int = 1, cutoff_hz: float = 1.5, order: int = 3) -> None:
        self._f = CausalLowPass(LowPassConfig(fs=fs, cutoff_hz=cutoff_hz, order=order), n_channels)
        self.flag = False
        self._last = np.zeros(n_channels)

    def step(self, mu: Array | float) -> Array | float:
        scalar = np.ndim(mu) == 0
        x = np.atleast_1d(np.asarray(mu, dtype=np.float64))
        self.flag = not bool(np.all(np.isfinite(x)))
        if not self.flag:
            self._last = self._f.step(x).copy()
        return float(self._last[0]) if scalar else self._last.copy()


def _rescale(cfg: SVRVMEConfig, fs: float) -> SVRVMEConfig:
    s = fs / cfg.fs
    return replace(
        cfg,
        fs=fs,
        m_lag=max(1, round(cfg.m_lag * s)),
        m_future=round(cfg.m_future * s),
        update_every=max(1, round(cfg.update_every * s)),
    )


def make_vme(kind: str = "default", *, fs: float = 100.0, n_channels: int = 1) -> VoluntaryEstimator:
    """Build a voluntary-movement estimator by name."""
    if kind == "iir":
        return IIRVME(fs, n_channels)
    if kind == "bmflc":
        return KFBMFLC(replace(DEFAULT_BMFLC, fs=fs), n_channels)
    if kind == "svr":
        return SVRVME(_rescale(DEFAULT_SVR, fs), n_channels)
    if kind == "default":
        return SVRVME(_rescale(DEFAULT_SVR, fs), n_channels)
    raise ConfigError(f"unknown estimator {kind!r}; use default, svr, bmflc or iir", field="vme.kind")
