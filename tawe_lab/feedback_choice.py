"""Which feedback suits a subject, read off an exo-off recording (docs/control.md "Shaping the
feedback").

The tremor-band-shaped feedback (examples/shaped_*.toml) is quiet and suppresses 89-95 % of
tremor within about 3-6.5 Hz, but it amplifies tremor above that (|S| > 1 at 8-15 Hz). For
higher-frequency tremor the choice is the text's loop with the BMFLC over 3-12 Hz. That loop
suppresses it but is not quiet. The rule: if under a tenth of the recording's 3-12 Hz power lies
above 6.5 Hz on both DOFs, choose the shaped loop; otherwise choose the wide band.

``advise(y, fs)``: y (n, 2) the measured wrist angles [wfe, rud] (rad) of an exo-off recording,
fs its rate (Hz). It returns {"recommended", "controller" (the [controller] keys to set),
"high_fraction" {wfe, rud}, "peak_hz" {wfe, rud}, "rule"}.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from tawe_engine.signals import TREMOR_BAND_HZ, band_power, peak_frequency
from tawe_lab.example_scenarios import load_example
from tawe_lab.sim import DOFS

__all__ = ["MAX_HIGH_FRACTION", "SPLIT_HZ", "advise", "controller_keys"]

SPLIT_HZ = 6.5
MAX_HIGH_FRACTION = 0.1
# the BMFLC over the whole 3-12 Hz band on a 0.5 Hz grid with a lower adaptation gain (Γ⁻¹ = 1 on
# this band saturated the torque at 2 N·m in 20 s checks; docs/control.md)
WIDE_BAND = {"bmflc_band_hz": [3.0, 12.0], "bmflc_step_hz": 0.5, "gamma_inv_bmflc": 0.8}


def controller_keys(name: str) -> dict[str, Any]:
    """The [controller] keys of a choice: ``shaped`` (read from examples/shaped_fixed.toml) or ``wide_band``."""
    if name == "wide_band":
        return dict(WIDE_BAND)
    if name == "shaped":
        return dict(_shaped_keys())
    raise ValueError(f"unknown feedback choice {name!r}: shaped or wide_band")


@functools.cache
def _shaped_keys() -> dict[str, Any]:
    """Read once: the example is package data, and every spectrum's advice names these keys."""
    ctl = load_example("shaped_fixed.toml")["controller"]
    return {k: v for k, v in ctl.items() if k.startswith("fb_") or k == "gamma_inv_bmflc"}


def advise(y: np.ndarray, fs: float) -> dict[str, Any]:
    """The rule (module docstring) on an exo-off recording y (n, 2), rad, at fs Hz."""
    y = np.asarray(y, dtype=float)
    if y.ndim != 2 or y.shape[1] != 2:
        raise ValueError("y must be (n, 2): [wfe, rud]")
    high = {}
    for j, d in enumerate(DOFS):
        total = band_power(y[:, j], fs)
        high[d] = band_power(y[:, j], fs, (SPLIT_HZ, TREMOR_BAND_HZ[1])) / total if total > 0 else 0.0
    peak = {d: peak_frequency(y[:, j], fs) for j, d in enumerate(DOFS)}
    chosen = "shaped" if max(high.values()) < MAX_HIGH_FRACTION else "wide_band"
    return {
        "recommended": chosen,
        "controller": controller_keys(chosen),
        "high_fraction": high,
        "peak_hz": peak,
        "rule": f"shaped when under {MAX_HIGH_FRACTION:.0%} of the 3-12 Hz power lies above {SPLIT_HZ:g} Hz on both DOFs,"
        " else the BMFLC over 3-12 Hz (wide_band)",
    }
