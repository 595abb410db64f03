"""Voluntary movement estimation: one entry point for the estimators of ch. 5.

    vme = make_vme("default", fs=250.0, n_channels=2)   # also "svr", "bmflc", "iir"
    s = vme.step(mu)

``"iir"`` is the causal 3rd-order 1.5 Hz Butterworth, ``"bmflc"`` KF-BMFLC (eq. 5.4),
``"svr"`` SVR-VME with the text's parameters (sec. 5.3), ``"default"`` the configuration the
engine uses (see docs/vme.md for how it was chosen). Window lengths given in samples at 100 Hz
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

__all__ = ["DEFAULT_SVR", "IIRVME", "KFBMFLC", "SVRVME", "BMFLCConfig", "SVRVMEConfig", "VoluntaryEstimator", "make_vme"]

Array = NDArray[np.float64]

# Until the vme-tune study sets it, the default SVR-VME uses DESIGN.md §5's starting point for
# amplitude-0.5 signals (c_Q = 1e-4, c_K = 2); the text's own c_Q = 1e3, c_K = 0.1 over-regularize.
DEFAULT_SVR = SVRVMEConfig(c_q=1e-4, c_k=2.0)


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
        return KFBMFLC(BMFLCConfig(fs=fs), n_channels)
    if kind == "svr":
        return SVRVME(_rescale(SVRVMEConfig(), fs), n_channels)
    if kind == "default":
        return SVRVME(_rescale(DEFAULT_SVR, fs), n_channels)
    raise ConfigError(f"unknown estimator {kind!r}; use default, svr, bmflc or iir", field="vme.kind")
