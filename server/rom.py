"""The range-of-motion test (issue #24): soft and hard ROM limits proposed from a run in which
the subject moved slowly through their comfortable range with the exoskeleton transparent.

The run is one of the subject's with the controller ``transparent`` (zero stiffness: the
exoskeleton follows) or ``off`` (worn, torque off): any other controller shapes the motion, so
its range is not the subject's. From the measured wrist angle y (what the engine's limits act on)
over the run's analysed rows (tawe_lab.protocols.analysed_rows), per DOF:

- observed range [lo, hi]: the 0.5th and 99.5th percentiles (one stray sample does not widen it);
- soft limits = the observed range (the controller removes output pushing beyond where the
  subject went by themselves);
- hard limits = the observed range widened by the margin each side (torque goes off beyond it),
  within the device's workspace (tawe_engine.safety.ROM_CEILING_RAD), and the soft limits kept
  at least 1° inside the hard ones (SafetyLimits requires hard_lo < soft_lo < soft_hi < hard_hi).

A run that moved a DOF through less than :data:`MIN_SPAN_DEG` proposes nothing (the subject did
not move through a range). The clinician adjusts the proposal and accepts it as a new version of
the subject's safety limits (``POST /safety-limits``, validated there like any other).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from server.run_metrics import RunSeries
from tawe_engine.safety import ROM_CEILING_RAD

__all__ = ["MIN_SPAN_DEG", "ROM_CONTROLLERS", "RomError", "propose_rom"]

MIN_SPAN_DEG = 10.0
ROM_CONTROLLERS = ("transparent", "off")
PERCENTILES = (0.5, 99.5)
_INSIDE_RAD = math.radians(1.0)
DOFS = ("WFE", "RUD")


class RomError(Exception):
    """No proposal from this run (why, for a 409)."""


def propose_rom(series: RunSeries, margin_deg: float, plot_points: int = 1500) -> dict[str, Any]:
    """The proposal from a run's rows: ``{"observed_deg", "soft_deg", "hard_deg", "soft_rad",
    "hard_rad", "margin_deg", "analysed_s", "plot": {"t_s", "wfe_deg", "rud_deg"}}`` (ranges as
    [[lo, hi] WFE, [lo, hi] RUD]; the plot decimated to about ``plot_points``)."""
    seg = series.analysed
    y = series.measured[seg]
    y = y[np.all(np.isfinite(y), axis=1)]
    if y.shape[0] < 250:
        raise RomError(f"the run has {y.shape[0]} usable samples of the measured angle; a ROM test needs at least 1 s")
    margin = math.radians(margin_deg)
    observed, soft, hard = [], [], []
    for j in range(2):
        lo, hi = (float(v) for v in np.percentile(y[:, j], PERCENTILES))
        if math.degrees(hi - lo) < MIN_SPAN_DEG:
            raise RomError(
                f"{DOFS[j]} moved through {math.degrees(hi - lo):.1f}° only: a ROM test needs the subject to move slowly"
                f" through their whole comfortable range (at least {MIN_SPAN_DEG:g}° on each DOF)"
            )
        clo, chi = ROM_CEILING_RAD[j]
        hlo, hhi = max(clo, lo - margin), min(chi, hi + margin)
        slo, shi = max(lo, hlo + _INSIDE_RAD), min(hi, hhi - _INSIDE_RAD)
        observed.append([lo, hi])
        hard.append([hlo, hhi])
        soft.append([slo, shi])
    step = max(1, series.t_s.size // plot_points)
    deg = np.degrees(series.measured[::step])
    return {
        "observed_deg": np.degrees(observed).round(2).tolist(),
        "soft_deg": np.degrees(soft).round(2).tolist(),
        "hard_deg": np.degrees(hard).round(2).tolist(),
        "soft_rad": soft,
        "hard_rad": hard,
        "margin_deg": margin_deg,
        "analysed_s": float(y.shape[0] / series.rate_hz),
        "plot": {
            "t_s": series.t_s[::step].round(3).tolist(),
            "wfe_deg": [None if not math.isfinite(v) else round(float(v), 3) for v in deg[:, 0]],
            "rud_deg": [None if not math.isfinite(v) else round(float(v), 3) for v in deg[:, 1]],
        },
    }
