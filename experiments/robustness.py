"""``tawe experiment robustness``: the shipped active controller on subjects the engine's model
does not match (issue #23).

The engine always starts from the published device and the nominal hand and wrist model
(docs/scenario.md); each case changes only the simulated subject:

- straps: d_a,1 and d_a,2 each offset by up to ±15 mm per axis (seeded uniform draws);
- hand mass ×0.6 and ×1.4 (±40 %);
- the wrist model: fwtr, wrwr, ellipsoidal (the controller assumes frtw);
- all at once: a strap draw, the heavy hand and the ellipsoidal wrist;

each under three tremor profiles: ``fixed`` (``examples/active_fixed.toml``: three components per
DOF, 3.3-5.8 Hz), ``sweep`` (``examples/active_sweep.toml``: two of them sweeping ±0.3 Hz) and
``high`` (the fixed profile moved to 7.5-12 Hz, outside the BMFLC band of 3-6.5 Hz, so only the
feedback acts on it). Each case runs ``tawe sim``'s headless simulation with its exo-off baseline
(same seed) and reports every key of ``tawe sim --json`` plus the divergence check of
``tawe experiment tawe-control`` (no trip, finite, the last fifth's tracking RMS ≤ 1.5 × the
second fifth's). Goals (issue #23): reduction ≥ 85 % on both DOFs, tracking ≤ 2°, |u| ≤ 2 N·m,
no divergence over 300 s.

``--variant``: the controller under test is the shipped active configuration (``shipped``), the
BMFLC over 3-12 Hz (``wide_band``), the tremor-band-shaped feedback of examples/shaped_*.toml
(``shaped``; docs/control.md "Shaping the feedback"), or one of the last two per subject
(``auto``), chosen from a 20 s exo-off recording of that subject before the run, as a clinician
would from the session's exo-off recording (:func:`choose_variant`).

300 s per case (20 s with ``--quick``, on a subset: nominal and all-at-once, fixed and high).
Cases run as tasks on Dask (tawe_lab.study: a LocalCluster of one worker per core, or
``--scheduler``); their results do not depend on where they run.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np

from experiments.plotting import plt, save
from tawe_engine.errors import SimulationError
from tawe_engine.params import TaweParams
from tawe_lab.example_scenarios import load_example
from tawe_lab.feedback_choice import MAX_HIGH_FRACTION, SPLIT_HZ, advise, controller_keys
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import run_scenario, run_simulation
from tawe_lab.study import run_tasks

__all__ = ["GOALS", "case_scenario", "cases", "run", "run_case"]

DOFS = ("wfe", "rud")
STRAP_MAX_M = 0.015
HAND_FACTORS = (0.6, 1.4)
WRISTS = ("fwtr", "wrwr", "ellipsoidal")
HIGH_HZ = {"wfe": (8.0, 10.0, 12.0), "rud": (7.5, 9.5, 11.5)}
WINDOWS = 5
DRIFT_LIMIT = 1.5
GOALS = {"reduction_min": 0.85, "tracking_max_deg": 2.0, "u_max_nm": 2.0}
FLOOR_PCT = -100.0  # the plot's lowest reduction (an amplified tremor below it is written, not drawn to scale)
# the controller under test: the shipped active configuration, or a variant of its [controller]
VARIANTS: dict[str, dict[str, Any]] = {
    "shipped": {},
    # the BMFLC over the whole 3-12 Hz tremor band (essential tremor reaches 12 Hz), on a 0.5 Hz
    # grid (19 frequencies per DOF, the shipped band has 15) and a lower adaptation gain
    # (tawe_lab.feedback_choice)
    "wide_band": controller_keys("wide_band"),
    # the tremor-band-shaped feedback of examples/shaped_fixed.toml (its keys, read from there)
    "shaped": controller_keys("shaped"),
    # one of the two per subject, chosen from a 20 s exo-off recording before the run by
    # tawe_lab.feedback_choice's rule (choose_variant)
    "auto": {},
}
AUTO_RECORDING_S = 20.0
AUTO_SKIP_S = 2.0


def _strap_draws(n: int, seed: int = 23) -> list[tuple[list[float], list[float]]]:
    rng = np.random.default_rng(seed)
    return [(list(rng.uniform(-STRAP_MAX_M, STRAP_MAX_M, 3)), list(rng.uniform(-STRAP_MAX_M, STRAP_MAX_M, 3))) for _ in range(n)]


def cases(quick: bool) -> list[dict[str, Any]]:
    """Every case: ``name``, ``mismatch`` (its group), ``tremor``, ``seed`` and ``subject`` (the
    [subject] overrides)."""
    p = TaweParams()
    hand = next(b.mass for b in p.bodies if b.name == "hand")
    straps = _strap_draws(1 if quick else 4)

    def strap(k: int) -> dict[str, Any]:
        d1, d2 = straps[k]
        return {"d_a1_m": [a + b for a, b in zip(p.l11, d1)], "d_a2_m": [a + b for a, b in zip(p.l12, d2)]}

    groups: list[tuple[str, str, dict[str, Any]]] = [("nominal", "nominal", {})]
    if not quick:
        groups += [(f"straps_{k + 1}", "straps", strap(k)) for k in range(len(straps))]
        groups += [(f"hand_x{f:g}", "hand mass", {"hand_mass_kg": hand * f}) for f in HAND_FACTORS]
        groups += [(f"wrist_{w}", "wrist model", {"wrist_model": w}) for w in WRISTS]
    groups.append(("all_at_once", "all at once", {**strap(0), "hand_mass_kg": hand * 1.4, "wrist_model": "ellipsoidal"}))
    profiles = ("fixed", "high") if quick else ("fixed", "sweep", "high")
    seeds = (11,) if quick else (11, 12)
    out = []
    for name, group, subject in groups:
        for tremor in profiles:
            # a second seed for the nominal subject and the worst case: the spread of one configuration
            for seed in seeds if name in ("nominal", "all_at_once") else seeds[:1]:
                out.append(
                    {"name": f"{name}/{tremor}/seed{seed}", "mismatch": group, "tremor": tremor, "seed": seed, "subject": subject}
                )
    return out


def choose_variant(case: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The ``auto`` rule (tawe_lab.feedback_choice.advise) on the case's subject: a 20 s exo-off
    recording (its own seed + 1000, not the run's), its measured y after the first 2 s. Returns
    (variant, what it measured)."""
    sc = case_scenario(case, AUTO_RECORDING_S, "shipped")
    sc["controller"].update(kind="off", active=False)
    sc["run"]["seed"] = case["seed"] + 1000
    scenario = parse_scenario(sc)
    ch = run_scenario(scenario).channels()
    a = advise(ch["rho_rad"][ch["t_s"] >= AUTO_SKIP_S], scenario.run.control_rate_hz)
    chosen = str(a["recommended"])
    return chosen, {"chosen_variant": chosen, "exo_off_high_fraction": a["high_fraction"], "exo_off_peak_hz": a["peak_hz"]}


def case_scenario(case: dict[str, Any], duration_s: float, variant: str = "shipped") -> dict[str, Any]:
    """The scenario of one case: the shipped active example of its tremor profile with the
    subject's overrides (and the variant's [controller] keys)."""
    sc = copy.deepcopy(load_example("active_sweep.toml" if case["tremor"] == "sweep" else "active_fixed.toml"))
    sc["controller"].update(VARIANTS[variant])
    sc["run"]["duration_s"] = duration_s
    sc["run"]["seed"] = case["seed"]
    sc["subject"] = {**sc.get("subject", {}), **case["subject"]}
    if case["tremor"] == "high":
        per_dof = {d: iter(HIGH_HZ[d]) for d in DOFS}
        for comp in sc["tremor"]:
            comp["freq_hz"] = next(per_dof[comp["dof"]])
    return sc


def run_case(case: dict[str, Any], duration_s: float, variant: str = "shipped") -> dict[str, Any]:
    """Worker: one case with its exo-off baseline; the ``tawe sim`` summary and the divergence check
    (``auto``: the variant chosen for the subject first, :func:`choose_variant`)."""
    choice: dict[str, Any] = {}
    if variant == "auto":
        variant, choice = choose_variant(case)
    res = run_simulation(parse_scenario(case_scenario(case, duration_s, variant)))
    s = res.summary
    ch = res.run.channels()
    t = ch["t_s"]
    err = ch["sim_rho_true_rad"] - ch["sim_rho_intended_rad"]
    T = float(t[-1]) + float(t[1] - t[0])
    ws = T / WINDOWS
    win = [float(np.sqrt(np.mean(err[(t >= k * ws) & (t < (k + 1) * ws)] ** 2))) for k in range(WINDOWS)]
    drift = win[-1] / win[1] if win[1] > 0 else math.inf
    finite = bool(np.all(np.isfinite(err)) and np.all(np.isfinite(ch["u_out_nm"])))
    trips = list(s.get("trips", []))  # type: ignore[call-overload]
    return {
        **case,
        "summary": s,
        "tracking_rms_per_window_rad": win,
        "drift_ratio": drift,
        "diverged": bool(trips) or not finite or not drift <= DRIFT_LIMIT,
        **choice,
    }


def _verdict(r: dict[str, Any]) -> dict[str, bool]:
    s = r["summary"]
    red = s["tremor_power_reduction"]
    trk = s["voluntary_tracking_rms_rad"]
    return {
        "reduction": all(red[d] >= GOALS["reduction_min"] for d in DOFS),
        "tracking": all(math.degrees(trk[d]) <= GOALS["tracking_max_deg"] for d in DOFS),
        "torque": s["max_abs_u_exo_nm"] <= GOALS["u_max_nm"],
        "no_divergence": not r["diverged"],
    }


def run(
    out_dir: Path,
    *,
    quick: bool = False,
    progress: Any = None,
    variant: str = "shipped",
    scheduler: str | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; the variants: {', '.join(VARIANTS)}")
    prog = progress or (lambda d, t: None)
    T = 20.0 if quick else 300.0
    todo = cases(quick)
    results: list[dict[str, Any]] = []
    prog(0.0, float(len(todo)))
    for name, res, err in run_tasks(run_case, ((c["name"], (c, T, variant)) for c in todo), scheduler=scheduler, workers=workers):
        if err is not None:
            raise SimulationError(f"robustness case {name}: {err}")
        results.append(res)
        prog(float(len(results)), float(len(todo)))
    order = {c["name"]: k for k, c in enumerate(todo)}
    results.sort(key=lambda r: order[r["name"]])
    rows: list[dict[str, Any]] = []
    for r in results:
        s = r["summary"]
        v = _verdict(r)
        rows.append({
            "name": r["name"], "mismatch": r["mismatch"], "tremor": r["tremor"], "seed": r["seed"], "subject": r["subject"],
            "tremor_power_reduction": s["tremor_power_reduction"],
            "voluntary_tracking_rms_deg": {d: math.degrees(s["voluntary_tracking_rms_rad"][d]) for d in DOFS},
            "max_abs_u_exo_nm": s["max_abs_u_exo_nm"],
            "u_exo_hf_rms_nm": s["u_exo_hf_rms_nm"],
            "broadband_floor_ratio": s["broadband_floor_ratio"],
            "drift_ratio": r["drift_ratio"],
            "diverged": r["diverged"],
            "trips": s["trips"],
            "meets_goals": v,
            **{k: r[k] for k in ("chosen_variant", "exo_off_high_fraction", "exo_off_peak_hz") if k in r},
        })  # fmt: skip
    plot = _plot(out_dir, rows, T, variant)
    worst = {d: min(r["tremor_power_reduction"][d] for r in rows) for d in DOFS}
    return {
        "experiment": "robustness",
        "quick": quick,
        "variant": variant,
        "controller_overrides": VARIANTS[variant],
        "duration_s": T,
        "goals": GOALS,
        "cases": rows,
        "n_cases": len(rows),
        "n_meeting_all_goals": sum(all(r["meets_goals"].values()) for r in rows),
        "worst_reduction": worst,
        "worst_reduction_in_band": {d: min(r["tremor_power_reduction"][d] for r in rows if r["tremor"] != "high") for d in DOFS},
        "max_tracking_rms_deg": max(max(r["voluntary_tracking_rms_deg"].values()) for r in rows),
        "max_abs_u_exo_nm": max(r["max_abs_u_exo_nm"] for r in rows),
        "any_diverged": any(r["diverged"] for r in rows),
        "plots": [plot],
    }


def _plot(out_dir: Path, rows: list[dict[str, Any]], T: float, variant: str = "shipped") -> str:
    """Suppression, tracking and torque per case, grouped by mismatch, one colour per tremor profile."""
    labels = list(dict.fromkeys(r["name"].rsplit("/", 2)[0] + "/" + r["name"].rsplit("/", 1)[1] for r in rows))
    x_of = {lab: k for k, lab in enumerate(labels)}
    colors = {"fixed": "tab:blue", "sweep": "tab:green", "high": "tab:red"}
    fig, ax = plt.subplots(3, 1, figsize=(max(9.0, 0.45 * len(labels) + 3), 10), sharex=True)
    for tremor, col in colors.items():
        sel = [r for r in rows if r["tremor"] == tremor]
        if not sel:
            continue
        xs = np.array([x_of[r["name"].rsplit("/", 2)[0] + "/" + r["name"].rsplit("/", 1)[1]] for r in sel], dtype=float)
        off = {"fixed": -0.2, "sweep": 0.0, "high": 0.2}[tremor]
        for marker, d in (("o", "wfe"), ("s", "rud")):
            red = np.array([100 * r["tremor_power_reduction"][d] for r in sel])
            ax[0].plot(xs + off, np.maximum(red, FLOOR_PCT), marker, color=col, ls="none",
                       label=f"{tremor} {d.upper()}", mfc=col if d == "wfe" else "none")  # fmt: skip
            for xv, v in zip(xs + off, red):  # an amplified tremor: drawn at the floor, its value written
                if v < FLOOR_PCT:
                    ax[0].annotate(f"{v:.0f}", (xv, FLOOR_PCT), xytext=(0, -9 if d == "wfe" else -17),
                                   textcoords="offset points", ha="center", fontsize=5, color=col)  # fmt: skip
            ax[1].plot(xs + off, [r["voluntary_tracking_rms_deg"][d] for r in sel], marker, color=col, ls="none",
                       mfc=col if d == "wfe" else "none")  # fmt: skip
        ax[2].plot(xs + off, [r["max_abs_u_exo_nm"] for r in sel], "^", color=col, ls="none", label=tremor)
    ax[0].axhline(100 * GOALS["reduction_min"], color="k", ls="--", lw=0.8)
    lowest = min(100 * min(r["tremor_power_reduction"].values()) for r in rows)
    ax[0].set_ylim(max(lowest, FLOOR_PCT) - (20 if lowest < FLOOR_PCT else 5), 102)
    ax[0].set_ylabel("tremor power reduction (%)" + (f"\n(below {FLOOR_PCT:g}: drawn at it)" if lowest < FLOOR_PCT else ""))
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].axhline(GOALS["tracking_max_deg"], color="k", ls="--", lw=0.8)
    ax[1].set_ylabel("tracking RMS (deg)")
    ax[2].axhline(GOALS["u_max_nm"], color="k", ls="--", lw=0.8)
    ax[2].set_ylabel("max |u_exo| (N·m)")
    ax[2].legend(fontsize=7)
    ax[2].set_xticks(range(len(labels)))
    ax[2].set_xticklabels(labels, rotation=60, ha="right", fontsize=7)
    if variant == "auto":
        what = (
            f"\ncontroller per subject: shaped when under {MAX_HIGH_FRACTION:.0%} of its exo-off 3-12 Hz power lies"
            f" above {SPLIT_HZ:g} Hz, else wide_band"
        )
    elif variant == "shipped":
        what = ""
    else:
        what = f"\ncontroller variant {variant}: " + ", ".join(f"{k} = {v}" for k, v in VARIANTS[variant].items())
    fig.suptitle(f"Robustness to the subject's model (engine: published device, nominal hand, frtw), {T:g} s per case{what}")
    fig.tight_layout()
    return save(fig, out_dir / "robustness.png")
