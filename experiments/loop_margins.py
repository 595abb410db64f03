"""``tawe experiment loop-margins``: the margins the feedback leaves, per DOF, with each way of
estimating ẏ, with the tremor-band shaping, and with the BMFLC term (issue #23: "say which design
and why, with the phase and gain margins").

The linear, per-DOF model of the closed loop at the neutral pose is the engine's
(:mod:`tawe_engine.control.loop_model`: the published device, nominal hand, the simulated
subject's PID inside the plant, zero-order hold), with the shipped IO-RAC gains. The encoder
noise is 1 LSB (the simulated sensor's) at each of the two servo encoders, mapped to y through
J_u. Reported per design: phase margin and its crossover, gain margin and its frequency, |S| at
the tremor frequencies (1 − |S|² is the power reduction the loop gives), the peak of |S|, and
the RMS of u above 15 Hz from the encoder noise (``u_exo_hf_rms_nm`` of ``tawe sim``, noise part).

``with_bmflc``: the same loops with the examples' BMFLC term (3-6.5 Hz, 0.25 Hz steps, the
controller's own phase compensation) as its exact linear equivalent, a bank of resonators: the
closed loop's spectral radius (< 1: stable), the peak of |S| and the mean of |S|² over
3.3-5.8 Hz (what is left of the tremor band's power, between the BMFLC's frequencies too).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.plotting import plt, save
from experiments.robustness import VARIANTS
from tawe_engine.control.controllers import TrackingController, shaping_config
from tawe_engine.control.feedback_shaping import FeedbackShapingConfig
from tawe_engine.control.loop_model import BmflcTerm, DofLoop, analyse, dof_loops
from tawe_engine.dynamics.reduced import ControlTargetingModel, neutral_inertia
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams
from tawe_engine.pipeline import DEFAULT_IORAC

__all__ = ["DESIGNS", "run", "shaping", "sigma_y"]

DOFS = ("wfe", "rud")
FS = 250.0
BAND = (3.3, 5.8)  # the examples' tremor components
DESIGNS: dict[str, tuple[str, float]] = {  # name: (estimator, cut-off or bandwidth in Hz)
    "difference_20hz": ("difference", 20.0),  # the text's feedback (examples/active_*.toml)
    "shaped_20hz": ("difference", 20.0),  # the same with the tremor-band shaping (examples/shaped_*.toml)
    "difference_10hz": ("difference", 10.0),
    "observer_10hz": ("observer", 10.0),
    "observer_15hz": ("observer", 15.0),
    "observer_20hz": ("observer", 20.0),
    "observer_30hz": ("observer", 30.0),
}
# name: (design, Γ⁻¹ of the BMFLC) — the examples' (active_*: 1, shaped_*: 0.1) and the shaped loop at 1
WITH_BMFLC: dict[str, tuple[str, float]] = {
    "difference_20hz_bmflc_1": ("difference_20hz", 1.0),
    "shaped_20hz_bmflc_0.1": ("shaped_20hz", 0.1),
    "shaped_20hz_bmflc_0.3": ("shaped_20hz", 0.3),
    "shaped_20hz_bmflc_1": ("shaped_20hz", 1.0),
}


def shaping(name: str) -> FeedbackShapingConfig | None:
    """The feedback shaping of a design: the shaped examples' (robustness's ``shaped`` variant)."""
    if not name.startswith("shaped"):
        return None
    return shaping_config(replace(DEFAULT_IORAC, dt=1.0 / FS, **VARIANTS["shaped"]))


def sigma_y() -> tuple[float, float]:
    """1 LSB of each of the two servo encoders at y, per DOF (rad)."""
    J_u = ControlTargetingModel(TaweParams()).evaluate(np.zeros(2)).J_u_exo
    lsb = 2 * math.pi / 4096
    inv = np.linalg.solve(J_u, np.eye(2))
    return (lsb * float(np.linalg.norm(inv[0])), lsb * float(np.linalg.norm(inv[1])))


def _bmflc(loop_index: int, gamma_inv: float) -> BmflcTerm:
    """The examples' BMFLC for one DOF, with the phase compensation the controller computes."""
    freqs = tuple(float(f) for f in np.arange(3.0, 6.5 + 1e-9, 0.25))
    cfg = replace(
        DEFAULT_IORAC,
        bmflc_freqs_hz=freqs,
        gamma_inv_bmflc=gamma_inv,
        bmflc_phase_inertia=neutral_inertia(TaweParams(), WristModel("frtw")),
    )
    phase = TrackingController(cfg, 10).bmflc_phase
    assert phase is not None
    return BmflcTerm(freqs, (gamma_inv,) * len(freqs), tuple(float(p) for p in phase[loop_index]))


def _band_power_left(r: dict[str, Any]) -> float:
    f, S = r["_f"], r["_S"]
    band = (f >= BAND[0]) & (f <= BAND[1])
    return float(np.mean(np.abs(S[band]) ** 2))


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    n = 3000 if quick else 12000
    loops = dof_loops(TaweParams(), WristModel("frtw"), DEFAULT_IORAC)
    sig = sigma_y()
    total = len(DESIGNS) + len(WITH_BMFLC)
    results: dict[str, dict[str, Any]] = {}
    for i, (name, (est, hz)) in enumerate(DESIGNS.items()):
        results[name] = {d: analyse(loops[j], FS, est, hz, shaping(name), sigma_y=sig[j], n=n) for j, d in enumerate(DOFS)}
        prog((i + 1) / total, 1.0)
    with_bmflc: dict[str, dict[str, Any]] = {}
    for i, (name, (design, gi)) in enumerate(WITH_BMFLC.items()):
        est, hz = DESIGNS[design]
        per = {}
        for j, d in enumerate(DOFS):
            r = analyse(loops[j], FS, est, hz, shaping(design), _bmflc(j, gi), sigma_y=sig[j], n=n)
            per[d] = {
                "stable": r["stable"],
                "spectral_radius": r["spectral_radius"],
                "max_abs_S": r["max_abs_S"],
                "f_max_abs_S_hz": r["f_max_abs_S_hz"],
                "band_power_left": _band_power_left(r),
                "band_power_left_without": _band_power_left(results[design][d]),
                "u_noise_rms_above_15hz_nm": r["u_noise_rms_above_15hz_nm"],
            }
        with_bmflc[name] = per
        prog((len(DESIGNS) + i + 1) / total, 1.0)
    plot = _plot(out_dir, results)
    clean = {
        name: {d: {k: v for k, v in r.items() if not k.startswith("_")} for d, r in per.items()} for name, per in results.items()
    }
    return {
        "experiment": "loop-margins",
        "quick": quick,
        "model": {d: _model_entry(loops[j], sig[j]) for j, d in enumerate(DOFS)},
        "designs": {
            name: {"estimator": e, "hz": hz, "shaping": VARIANTS["shaped"] if shaping(name) else None}
            for name, (e, hz) in DESIGNS.items()
        },
        "shipped": "difference_20hz",
        "margins": clean,
        "with_bmflc": with_bmflc,
        "band_hz": list(BAND),
        "plots": [plot],
    }


def _model_entry(loop: DofLoop, sig: float) -> dict[str, float]:
    return {
        "M": loop.inertia,
        "b": loop.damping,
        "kp": loop.user_kp,
        "ki": loop.user_ki,
        "kd": loop.user_kd,
        "D": loop.feedback,
        "K_eps": loop.k_eps,
        "sigma_y": sig,
    }


def _plot(out_dir: Path, results: dict[str, dict[str, Any]]) -> str:
    fig, ax = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for name, per in results.items():
        r = per["wfe"]
        f = r["_f"]
        ls = "-" if name.startswith("observer") else ":" if name.startswith("shaped") else "--"
        lw = 2.0 if name in ("difference_20hz", "shaped_20hz") else 1.0
        ax[0].semilogx(f, 20 * np.log10(np.abs(r["_L"])), ls, lw=lw, label=name)
        ax[1].semilogx(f, np.degrees(np.unwrap(np.angle(r["_L"]))), ls, lw=lw)
        ax[2].semilogx(f, 20 * np.log10(np.abs(r["_S"])), ls, lw=lw)
    ax[0].axhline(0, color="k", lw=0.6)
    ax[0].set_ylabel("|L| (dB)")
    ax[0].legend(fontsize=7, ncol=2)
    ax[1].axhline(-180, color="k", lw=0.6)
    ax[1].set_ylabel("∠L (deg)")
    ax[2].axhline(0, color="k", lw=0.6)
    ax[2].axvspan(*BAND, color="0.9")
    ax[2].set_ylabel("|S| (dB)")
    ax[2].set_xlabel("f (Hz)")
    ax[2].set_xlim(0.5, FS / 2)
    fig.suptitle("WFE loop at the neutral pose: IO-RAC feedback with each ẏ estimator and the shaping (shaded: the tremor)")
    fig.tight_layout()
    return save(fig, out_dir / "loop_margins.png")
