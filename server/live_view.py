"""The live view of a run: what the console and the 3D view show while it runs — the tremor-band
power and peak frequency of the wrist angles over the last LIVE_BAND_S (from the rows the recorder reads) and the
newest telemetry row for the 3D view (from a ring reader of its own)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.signals import band_power, peak_frequency
from tawe_engine.telemetry import TELEMETRY

__all__ = ["LIVE_BAND_S", "LiveView"]

LIVE_BAND_S = 2.0  # window of the live tremor-band power


class LiveView:
    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        # the last LIVE_BAND_S of [y wfe, y rud, true wfe, true rud] and their 3-12 Hz power
        self.recent: NDArray[np.float64] = np.full((round(LIVE_BAND_S * rate_hz), 4), np.nan)
        self.band_power: NDArray[np.float64] = np.full(4, np.nan)
        self.peak_hz: NDArray[np.float64] = np.full(4, np.nan)  # the 3-12 Hz peak of each (resolution 1 / LIVE_BAND_S)
        self._view_reader: Any = None
        self._view_row: NDArray[np.float64] | None = None

    def add(self, rows: NDArray[np.float64]) -> None:
        """Telemetry rows (n, width) just recorded: refresh the band power."""
        if not rows.shape[0]:
            return
        sl = TELEMETRY.slices
        new = np.hstack([rows[:, sl["rho_rad"]], rows[:, sl["sim_rho_true_rad"]]])[-self.recent.shape[0] :]
        self.recent = np.vstack([self.recent[new.shape[0] :], new])
        for j in range(4):
            col = self.recent[:, j]
            ok = bool(np.all(np.isfinite(col)))
            self.band_power[j] = band_power(col, self.rate_hz) if ok else np.nan
            self.peak_hz[j] = peak_frequency(col, self.rate_hz) if ok else np.nan

    def view_row(self, ring: Any) -> NDArray[np.float64] | None:
        """The newest row of ``ring`` (the worker's telemetry ring; None: not yet any)."""
        if self._view_reader is None:
            if ring is None:
                return None
            self._view_reader = ring.reader()
        rows, _ = self._view_reader.read()
        if rows.shape[0]:
            self._view_row = rows[-1].copy()
        return self._view_row
