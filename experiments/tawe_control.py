"""``tawe experiment tawe-control``: IO-RAC on TAWE (sec. 4.4.2, Fig. 4.13-4.15), through the full
engine (:mod:`tawe_engine.pipeline`) on the simulated plant.

Cases (each ``duration`` s, 300 by default; the goal is no divergence over 300 s):

- ``known`` (Fig. 4.13): known wrist kinematics (``estimation.kinematics = "known"``), no
  disturbance, no sensor noise, no tremor. As in the text, the user's own controller is not used
  (user PID gains zero) and the exoskeleton tracks a trajectory defined in advance
  (``controller.reference = "intended"``), compensating the unknown hand's gravity load adaptively.
- ``wki`` (Fig. 4.14): the same task with unknown kinematics — the subject's straps sit
  ``STRAP_SHIFT_M`` away from the nominal places, so d_a,1 and d_a,2 differ from the published
  subject the WKI starts from — with sensor noise and a forearm-acceleration disturbance; y comes
  from the WKI in the loop.
- ``fixed_passive`` / ``fixed_active`` (Fig. 4.15): synthesized 3-6 Hz tremor (three fixed
  components per DOF, ``examples/active_fixed.toml``) with the user's PID and the VME-planned
  reference, the product's configuration; IO-RAC without (passive) and with (active) the BMFLC
  term; each against the same scenario and seed with the exoskeleton off.
- ``sweep_passive`` / ``sweep_active``: the same with sweeping tremor frequencies
  (``examples/active_sweep.toml``).

Metrics: tracking error = true wrist angle − the intended trajectory (which is r_y itself in the
first two cases), over t ≥ 1 s for ``known``/``wki`` ("after the first second") and over
t ≥ exo_on + 2 s for the tremor cases (as ``tawe sim``); tremor-power reduction = 1 − P_on / P_off
with P the 3-12 Hz band power of the true wrist angle. Divergence check: no trip, a finite state,
and the tracking RMS of the last fifth of the run at most 1.5 × that of the second fifth (the
first holds the transient).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.plotting import plt, save
from tawe_engine.errors import SimulationError
from tawe_engine.params import TaweParams
from tawe_engine.signals import TREMOR_BAND_HZ, band_power
from tawe_lab.example_scenarios import load_example
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import run_scenario
from tawe_lab.study import run_tasks

__all__ = ["CASES", "run"]

Array = NDArray[np.float64]
DOFS = ("wfe", "rud")
FS = 250.0
STRAP_SHIFT_M = ((0.00628, 0.01, 0.006), (0.005, -0.007, 0.004))  # true − published d_a,1 and d_a,2
WINDOWS = 5  # the run is cut into this many windows for the divergence check (60 s at 300 s)
DRIFT_LIMIT = 1.5
CASES = ("known", "wki", "fixed_passive", "fixed_active", "sweep_passive", "sweep_active")
KEEP = ("t_s", "sim_rho_true_rad", "sim_rho_intended_rad", "r_rad", "rho_rad", "u_out_nm", "p_hat_hand_mass_kg",
        "wki_d_a1_m", "wki_d_a2_m", "engine_state")  # fmt: skip


def _tracking_task(*, known: bool, duration: float) -> dict[str, Any]:
    """The text's tracking set-up: user's controller off, r_y prescribed, no tremor."""
    p = TaweParams()
    sc: dict[str, Any] = {
        "run": {"duration_s": duration, "seed": 3},
        "subject": {"user_pid": {"kp": [0.0, 0.0], "ki": [0.0, 0.0], "kd": [0.0, 0.0]}},
        "voluntary": {"amplitude_rad": [0.4, 0.2], "freq_hz": [[0.15, 0.2, 0.25, 0.3, 0.4], [0.12, 0.2, 0.27, 0.35]]},
        "controller": {"kind": "iorac", "exo_on_s": 0.0, "reference": "intended"},
        "estimation": {"kinematics": "known" if known else "identified"},
    }
    if not known:
        sc["subject"]["d_a1_m"] = [a + b for a, b in zip(p.l11, STRAP_SHIFT_M[0])]
        sc["subject"]["d_a2_m"] = [a + b for a, b in zip(p.l12, STRAP_SHIFT_M[1])]
        sc["noise"] = {"encoder": True, "imu": True}
        sc["base_excitation"] = {"amplitude_m_s2": [1.0, 1.0, 0.5], "freq_hz": [0.7, 1.3, 2.1]}
    return sc


def _tremor_task(example: str, *, active: bool | None, duration: float) -> dict[str, Any]:
    """An example scenario at ``duration``; active None = the exoskeleton off (baseline)."""
    sc = load_example(example)
    sc["run"]["duration_s"] = duration
    if active is None:
        sc["controller"] = {**sc["controller"], "kind": "off", "active": False}
    else:
        sc["controller"] = {**sc["controller"], "active": active}
    return sc


def _simulate(data: dict[str, Any]) -> dict[str, Any]:
    """Worker: one scenario through the headless engine; the channels the study needs."""

    res = run_scenario(parse_scenario(data))
    ch = res.channels()
    return {
        "channels": {k: ch[k] for k in KEEP},
        "trips": [e for e in res.events if e["kind"] == "trip"],
        "wall_s": res.wall_s,
    }


def _rms(x: Array) -> dict[str, float]:
    return {d: float(np.sqrt(np.mean(x[:, j] ** 2))) for j, d in enumerate(DOFS)}


def _metrics(out: dict[str, Any], t0: float) -> dict[str, Any]:
    ch = out["channels"]
    t = ch["t_s"]
    err = ch["sim_rho_true_rad"] - ch["sim_rho_intended_rad"]
    seg = t >= t0 - 1e-9
    u = ch["u_out_nm"]
    T = float(t[-1] + 1.0 / FS)
    ws = T / WINDOWS
    windows = [(k * ws, (k + 1) * ws) for k in range(WINDOWS)]
    win_rms = [float(np.sqrt(np.mean(np.sum(err[(t >= a) & (t < b)] ** 2, axis=1) / 2))) for a, b in windows]
    finite = bool(np.all(np.isfinite(err)) and np.all(np.isfinite(u)))
    drift = win_rms[-1] / win_rms[1] if win_rms[1] > 0 else math.inf
    m: dict[str, Any] = {
        "tracking_rms_rad": _rms(err[seg]),
        "max_abs_u_exo_nm": float(np.max(np.abs(u[seg]))),
        "max_abs_u_exo_first_s_nm": float(np.max(np.abs(u[t < t0]))) if np.any(t < t0) else 0.0,
        "wki_rho_error_rms_rad": _rms((ch["rho_rad"] - ch["sim_rho_true_rad"])[seg]),
        "p_hat_hand_mass_kg_final": float(ch["p_hat_hand_mass_kg"][-1]),
        "tracking_rms_per_window_rad": win_rms,
        "window_s": ws,
        "drift_ratio": drift,
        "trips": out["trips"],
        "diverged": bool(out["trips"]) or not finite or not drift <= DRIFT_LIMIT,
        "wall_s": out["wall_s"],
    }
    return m


def run(
    out_dir: Path, *, quick: bool = False, progress: Any = None, scheduler: str | None = None, workers: int | None = None
) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    T = 40.0 if quick else 300.0
    tasks: dict[str, dict[str, Any]] = {
        "known": _tracking_task(known=True, duration=T),
        "wki": _tracking_task(known=False, duration=T),
    }
    for kind, example in (("fixed", "active_fixed.toml"), ("sweep", "active_sweep.toml")):
        tasks[f"{kind}_off"] = _tremor_task(example, active=None, duration=T)
        tasks[f"{kind}_passive"] = _tremor_task(example, active=False, duration=T)
        tasks[f"{kind}_active"] = _tremor_task(example, active=True, duration=T)
    outs: dict[str, dict[str, Any]] = {}
    prog(0.0, float(len(tasks)))
    for name, out, err in run_tasks(_simulate, ((n, (d,)) for n, d in tasks.items()), scheduler=scheduler, workers=workers):
        if err is not None:  # tasks on Dask (tawe_lab.study)
            raise SimulationError(f"tawe-control case {name}: {err}")
        outs[name] = out
        prog(float(len(outs)), float(len(tasks)))

    cases: dict[str, dict[str, Any]] = {}
    p = TaweParams()
    for name in ("known", "wki"):
        cases[name] = _metrics(outs[name], 1.0)
    da1_true = np.add(p.l11, STRAP_SHIFT_M[0])
    da2_true = np.add(p.l12, STRAP_SHIFT_M[1])
    wch = outs["wki"]["channels"]
    cases["wki"]["d_a1_err_mm_final"] = float(np.linalg.norm(wch["wki_d_a1_m"][-1] - da1_true) * 1e3)
    cases["wki"]["d_a2_err_mm_final"] = float(np.linalg.norm(wch["wki_d_a2_m"][-1] - da2_true) * 1e3)
    cases["wki"]["d_a1_err_mm_initial"] = float(np.linalg.norm(np.subtract(p.l11, da1_true)) * 1e3)
    cases["wki"]["d_a2_err_mm_initial"] = float(np.linalg.norm(np.subtract(p.l12, da2_true)) * 1e3)
    reduction: dict[str, dict[str, dict[str, float]]] = {"passive": {}, "active": {}}
    for kind, example in (("fixed", "active_fixed.toml"), ("sweep", "active_sweep.toml")):
        t0 = float(load_example(example)["controller"]["exo_on_s"]) + 2.0
        off = outs[f"{kind}_off"]["channels"]
        seg = off["t_s"] >= t0 - 1e-9
        p_off = {d: band_power(off["sim_rho_true_rad"][seg, j], FS) for j, d in enumerate(DOFS)}
        for mode in ("passive", "active"):
            name = f"{kind}_{mode}"
            m = _metrics(outs[name], t0)
            rho = outs[name]["channels"]["sim_rho_true_rad"]
            p_on = {d: band_power(rho[seg, j], FS) for j, d in enumerate(DOFS)}
            m["tremor_band_power_rad2"] = p_on
            m["baseline_tremor_band_power_rad2"] = p_off
            m["tremor_power_reduction"] = {d: 1.0 - p_on[d] / p_off[d] for d in DOFS}
            reduction[mode][kind] = m["tremor_power_reduction"]
            cases[name] = m
    plots = _plots(out_dir, outs, cases)
    return {
        "experiment": "tawe-control",
        "quick": quick,
        "duration_s": T,
        "tremor_band_hz": list(TREMOR_BAND_HZ),
        "hand_mass_true_kg": float(next(b.mass for b in p.bodies if b.name == "hand")),
        "strap_shift_m": [list(v) for v in STRAP_SHIFT_M],
        "tracking_rms_rad": {n: c["tracking_rms_rad"] for n, c in cases.items()},
        "max_abs_u_exo_nm": {n: c["max_abs_u_exo_nm"] for n, c in cases.items()},
        "tremor_power_reduction": {mode: reduction[mode]["fixed"] for mode in ("passive", "active")},
        "tremor_power_reduction_sweep": {mode: reduction[mode]["sweep"] for mode in ("passive", "active")},
        "diverged": {n: c["diverged"] for n, c in cases.items()},
        "cases": cases,
        "plots": plots,
    }


def _plots(out_dir: Path, outs: dict[str, dict[str, Any]], cases: dict[str, dict[str, Any]]) -> list[str]:
    paths = []
    for name, title in (("known", "Fig. 4.13: known kinematics, no disturbance"),
                        ("wki", "Fig. 4.14: WKI in the loop, shifted straps, disturbance and noise")):  # fmt: skip
        ch = outs[name]["channels"]
        t = ch["t_s"]
        w = t <= 30.0
        fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
        for j, d in enumerate(DOFS):
            ax[j].plot(t[w], np.degrees(ch["r_rad"][w, j]), "k--", lw=1, label="r_y")
            ax[j].plot(t[w], np.degrees(ch["sim_rho_true_rad"][w, j]), lw=1, label="y (true)")
            ax[j].plot(t[w], np.degrees(ch["rho_rad"][w, j]), lw=0.8, alpha=0.7, label="ŷ (WKI)")
            ax[j].set_ylabel(f"{d.upper()} (deg)")
        ax[0].legend(fontsize=8, ncol=3)
        ax[2].plot(t[w], np.degrees(ch["sim_rho_true_rad"][w] - ch["sim_rho_intended_rad"][w]), lw=0.8)
        ax[2].set_ylabel("error (deg)")
        ax[2].legend(["WFE", "RUD"], fontsize=8)
        ax[3].plot(t[w], ch["u_out_nm"][w], lw=0.8)
        ax[3].set_ylabel("u_exo (N·m)")
        ax[3].legend(["servo 1", "servo 2"], fontsize=8)
        ax[3].set_xlabel("t (s)")
        fig.suptitle(title)
        paths.append(save(fig, out_dir / f"tawe_control_{name}.png"))
    # Fig. 4.15: passive vs active, error and input, and the spectra against the exo off
    fig, ax = plt.subplots(3, 2, figsize=(12, 9))
    for col, mode in enumerate(("passive", "active")):
        ch = outs[f"fixed_{mode}"]["channels"]
        t = ch["t_s"]
        w = (t >= 10.0) & (t <= 20.0)
        ax[0, col].plot(t[w], np.degrees(ch["sim_rho_true_rad"][w] - ch["sim_rho_intended_rad"][w]), lw=0.7)
        ax[0, col].set_title(f"{mode}: tracking error (deg)")
        ax[0, col].legend(["WFE", "RUD"], fontsize=8)
        ax[1, col].plot(t[w], ch["u_out_nm"][w], lw=0.7)
        ax[1, col].set_title(f"{mode}: u_exo (N·m)")
        ax[1, col].legend(["servo 1", "servo 2"], fontsize=8)
        ax[1, col].set_xlabel("t (s)")
    for col, d in enumerate(DOFS):
        for name, lab in (("fixed_off", "exo off"), ("fixed_passive", "passive"), ("fixed_active", "active")):
            x = outs[name]["channels"]["sim_rho_true_rad"][int(7 * FS) :, col]
            f = np.fft.rfftfreq(x.size, 1.0 / FS)
            X = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size))) * 2 / x.size
            band = (f >= 1.0) & (f <= 12.0)
            ax[2, col].semilogy(f[band], np.degrees(X[band]), lw=0.7, label=lab)
        ax[2, col].set_title(f"{d.upper()} spectrum of the true angle (deg)")
        ax[2, col].set_xlabel("f (Hz)")
        ax[2, col].legend(fontsize=8)
    fig.suptitle("Fig. 4.15: passive vs active suppression of fixed-frequency 3-6 Hz tremor")
    fig.tight_layout()
    paths.append(save(fig, out_dir / "tawe_control_suppression.png"))
    # divergence view: tracking RMS per window over the whole run
    fig, ax = plt.subplots(figsize=(10, 4))
    for name, c in cases.items():
        wins = c["tracking_rms_per_window_rad"]
        ax.plot((np.arange(len(wins)) + 0.5) * c["window_s"], np.degrees(wins), "o-", label=name)
    ax.set_xlabel("t (s), window centre")
    ax.set_ylabel("tracking RMS per window (deg)")
    ax.set_yscale("log")
    ax.legend(fontsize=8, ncol=3)
    ax.set_title("No divergence: tracking error per window")
    paths.append(save(fig, out_dir / "tawe_control_windows.png"))
    return paths
