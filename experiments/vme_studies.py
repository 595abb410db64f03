"""VME reproductions (ch. 5): ``vme-synth`` (Fig. 5.3-5.4), ``vme-horizon`` (Fig. 5.6),
``vme-noise`` (Fig. 5.7), ``vme-transient`` (Fig. 5.8), ``vme-offband`` (Fig. 5.2c) and
``vme-tune``. Signals: 30 s at 100 Hz, normalized to 0.5 amplitude (sec. 5.1); scores against the
zero-phase low-pass over 20 s after a 5 s warm-up (sec. 5.3). See docs/vme.md."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.plotting import plt, save
from tawe_engine.errors import SimulationError
from tawe_engine.estimation.bmflc import KFBMFLC, BMFLCConfig
from tawe_engine.estimation.lowpass import zero_phase_lowpass
from tawe_engine.estimation.svr_vme import SVRVME, SVRVMEConfig
from tawe_engine.estimation.vme import DEFAULT_BMFLC, DEFAULT_SVR, IIRVME
from tawe_engine.signals import synth_tremor_signal, vme_metrics
from tawe_lab.study import run_tasks

__all__ = ["run_horizon", "run_noise", "run_offband", "run_synth", "run_transient", "run_tune"]

Array = NDArray[np.float64]
FS = 100.0
TRIAL_SEEDS = list(range(1, 50))  # the 49 evaluation trials
TRAIN_SEEDS = list(range(1001, 1011))  # 10 tuning trials, disjoint from the 49
Factory = Callable[[], Any]

ESTIMATORS: dict[str, Factory] = {
    "iir": lambda: IIRVME(FS),
    "bmflc": lambda: KFBMFLC(DEFAULT_BMFLC),
    "svr": lambda: SVRVME(DEFAULT_SVR),
}
TEXT_DEFAULTS: dict[str, Factory] = {
    "bmflc": lambda: KFBMFLC(BMFLCConfig()),
    "svr": lambda: SVRVME(SVRVMEConfig()),
}


def _signals(seeds: list[int], **kw: Any) -> list[tuple[Array, Array]]:
    out = []
    for s in seeds:
        mu, _, _ = synth_tremor_signal(np.random.default_rng(s), **kw)
        out.append((mu, zero_phase_lowpass(mu)))
    return out


def _run(make: Factory | None, mu: Array) -> Array:
    if make is None:
        return mu
    v = make()
    return np.array([v.step(m) for m in mu])


def _score(make: Factory | None, sigs: list[tuple[Array, Array]]) -> list[dict[str, float]]:
    return [vme_metrics(_run(make, mu), ref, FS) for mu, ref in sigs]


def _trace_plot(
    mu: Array, ref: Array, curves: dict[str, Factory], path: Path, *, xlim: tuple[float, float] | None, mu_label: str
) -> str:
    """μ, the zero-phase reference and each estimator's output over one signal."""
    t = np.arange(mu.size) / FS
    fig, ax = plt.subplots(figsize=(11, 4))
    ax.plot(t, mu, color="0.8", label=mu_label)
    ax.plot(t, ref, "k", lw=2, label="zero-phase low-pass (reference)")
    for name, make in curves.items():
        ax.plot(t, _run(make, mu), label=name)
    if xlim:
        ax.set_xlim(*xlim)
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8, ncol=3)
    return save(fig, path)


def _medians(rows: list[dict[str, float]]) -> dict[str, float]:
    return {
        "ie2": float(np.median([r["ie2"] for r in rows])),
        "ide2": float(np.median([r["ide2"] for r in rows])),
        "delay_ms": float(np.median([r["delay_s"] for r in rows]) * 1e3),
    }


# ----------------------------------------------------------------------------- vme-synth


def synth_trial(seed: int) -> dict[str, dict[str, float]]:
    """One vme-synth trial (a Dask task): every estimator, and the SVR with the text's
    defaults, on the synthesized signal of ``seed``."""
    mu, ref = _signals([seed])[0]
    out = {name: vme_metrics(_run(ESTIMATORS.get(name), mu), ref, FS) for name in ["raw", *ESTIMATORS]}
    out["svr_text_defaults"] = vme_metrics(_run(TEXT_DEFAULTS["svr"], mu), ref, FS)
    return out


def run_synth(
    out_dir: Path, *, quick: bool = False, progress: Any = None, scheduler: str | None = None, workers: int | None = None
) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    seeds = TRIAL_SEEDS[:8] if quick else TRIAL_SEEDS
    names = ["raw", *ESTIMATORS]
    trials: dict[int, dict[str, dict[str, float]]] = {}
    # the trials as Dask tasks (tawe_lab.study); --quick's 8 (about a second each) here, unless a
    # cluster is asked for: a cluster's start would be most of their time
    local = quick and scheduler is None and workers is None
    items = ((f"vme-synth-{s}", (s,)) for s in seeds)
    for key, res, err in run_tasks(synth_trial, items, scheduler=scheduler, workers=workers, in_process=local):
        if err is not None:
            raise SimulationError(f"vme-synth trial {key}: {err}")
        trials[int(key.rsplit("-", 1)[1])] = res
        prog(len(trials), len(seeds))
    rows: dict[str, list[dict[str, float]]] = {n: [trials[s][n] for s in seeds] for n in names}
    rows_text_svr = [trials[s]["svr_text_defaults"] for s in seeds]
    sigs = _signals(seeds[:1])  # the trace plot's signal
    med = {n: _medians(r) for n, r in rows.items()}
    wins = int(sum(s["ie2"] < b["ie2"] for s, b in zip(rows["svr"], rows["bmflc"], strict=True)))
    # Fig. 5.4-style box plots and a Fig. 5.3-style trace
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
    for j, (key, lab) in enumerate((("ie2", "∫e² dt"), ("ide2", "∫ė² dt"), ("delay_s", "delay (ms)"))):
        data = [[r[key] * (1e3 if key == "delay_s" else 1.0) for r in rows[n]] for n in names]
        ax[j].boxplot(data, tick_labels=names)
        ax[j].set_title(lab)
        if key != "delay_s":
            ax[j].set_yscale("log")
    fig.suptitle(f"{len(seeds)} synthesized trials: raw, IIR, KF-BMFLC, SVR-VME (engine defaults)")
    p1 = save(fig, out_dir / "vme_synth_box.png")
    p2 = _trace_plot(*sigs[0], ESTIMATORS, out_dir / "vme_synth_trace.png", xlim=(10, 20), mu_label="μ (full movement)")
    return {
        "experiment": "vme-synth",
        "quick": quick,
        "trials": len(seeds),
        "median_ie2": {n: med[n]["ie2"] for n in names},
        "median_ide2": {n: med[n]["ide2"] for n in names},
        "median_delay_ms": {n: med[n]["delay_ms"] for n in names},
        "svr_wins_vs_bmflc": wins,
        "svr_text_defaults": _medians(rows_text_svr),
        "per_trial": {n: rows[n] for n in names},
        "plots": [p1, p2],
    }


# ----------------------------------------------------------------------------- vme-horizon / noise / transient / offband


def run_horizon(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    sigs = _signals(TRIAL_SEEDS[:4] if quick else TRIAL_SEEDS[:15])
    horizons = [0, 10, 20] if quick else [0, 5, 10, 15, 20, 25, 30]
    res = []
    for i, h in enumerate(horizons):
        cfg = replace(DEFAULT_SVR, m_future=h)
        res.append({"m_future": h, **_medians(_score(partial(SVRVME, cfg), sigs))})
        prog(i + 1, len(horizons))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(horizons, [r["ie2"] for r in res], "o-")
    ax[0].set_ylabel("median ∫e² dt")
    ax[1].plot(horizons, [r["delay_ms"] for r in res], "o-")
    ax[1].set_ylabel("median delay (ms)")
    for a in ax:
        a.set_xlabel("prediction horizon m_future (samples at 100 Hz)")
    p = save(fig, out_dir / "vme_horizon.png")
    return {"experiment": "vme-horizon", "quick": quick, "trials": len(sigs), "horizons": res, "plots": [p]}


def run_noise(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    seeds = TRIAL_SEEDS[:4] if quick else TRIAL_SEEDS[:15]
    levels = [0.0, 0.02] if quick else [0.0, 0.005, 0.01, 0.02, 0.05]
    out: dict[str, list[dict[str, float]]] = {n: [] for n in ["raw", *ESTIMATORS]}
    for i, sd in enumerate(levels):
        sigs = _signals(seeds, noise_std=sd)
        for n in out:
            out[n].append({"noise_std": sd, **_medians(_score(ESTIMATORS.get(n), sigs))})
        prog(i + 1, len(levels))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for n, rows in out.items():
        ax[0].semilogy(levels, [r["ie2"] for r in rows], "o-", label=n)
        ax[1].plot(levels, [r["delay_ms"] for r in rows], "o-", label=n)
    ax[0].set_ylabel("median ∫e² dt")
    ax[1].set_ylabel("median delay (ms)")
    for a in ax:
        a.set_xlabel("white noise σ (signal amplitude 0.5)")
        a.legend(fontsize=8)
    p = save(fig, out_dir / "vme_noise.png")
    return {"experiment": "vme-noise", "quick": quick, "trials": len(seeds), "by_estimator": out, "plots": [p]}


def run_transient(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    sigs = _signals(TRIAL_SEEDS[:4] if quick else TRIAL_SEEDS[:15], jumps=2)
    res = {n: _medians(_score(ESTIMATORS.get(n), sigs)) for n in ["raw", *ESTIMATORS]}
    prog(1, 1)
    p = _trace_plot(*sigs[0], ESTIMATORS, out_dir / "vme_transient.png", xlim=None, mu_label="μ with jumps")
    return {"experiment": "vme-transient", "quick": quick, "trials": len(sigs), "medians": res, "plots": [p]}


def run_offband(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Fig. 5.2c: a BMFLC band of 8-13 Hz against 3-6 Hz tremor."""
    prog = progress or (lambda d, t: None)
    sigs = _signals(TRIAL_SEEDS[:4] if quick else TRIAL_SEEDS[:15])
    off = replace(DEFAULT_BMFLC, band_lo_hz=8.0, band_hi_hz=13.0)
    res = {
        "bmflc_in_band": _medians(_score(lambda: KFBMFLC(DEFAULT_BMFLC), sigs)),
        "bmflc_off_band": _medians(_score(lambda: KFBMFLC(off), sigs)),
        "iir": _medians(_score(ESTIMATORS["iir"], sigs)),
    }
    prog(1, 1)
    curves: dict[str, Factory] = {
        "BMFLC 3-13 Hz": partial(KFBMFLC, DEFAULT_BMFLC),
        "BMFLC 8-13 Hz (off band)": partial(KFBMFLC, off),
    }
    p = _trace_plot(*sigs[0], curves, out_dir / "vme_offband.png", xlim=(10, 16), mu_label="μ")
    return {"experiment": "vme-offband", "quick": quick, "trials": len(sigs), **res, "plots": [p]}


# ----------------------------------------------------------------------------- vme-tune


def _select(rows: list[dict[str, Any]], delay_limit_ms: float = 20.0) -> dict[str, Any]:
    """Lowest median ∫e² among configurations with median delay ≤ the limit, else lowest ∫e²."""
    ok = [r for r in rows if r["delay_ms"] <= delay_limit_ms]
    pool = ok or rows
    return min(pool, key=lambda r: r["ie2"])


def run_tune(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Sweep SVR-VME (c_Q, c_K, m_lag, m_future) and KF-BMFLC (process noise) on 10 training
    seeds disjoint from the 49; report the 49 with the text's defaults and with the tuned values."""
    prog = progress or (lambda d, t: None)
    train = _signals(TRAIN_SEEDS[:3] if quick else TRAIN_SEEDS)
    if quick:
        svr_grid = list(itertools.product([1e-5, 1e-4], [2.0, 4.0], [50], [10, 20]))
        bm_grid = list(itertools.product([1e-6, 1e-5], [1e-3, 1e-2]))
    else:
        svr_grid = list(itertools.product([1e-5, 1e-4, 1e-3], [2.0, 4.0, 8.0, 16.0, 32.0, 64.0], [25, 50], [10, 20, 25]))
        bm_grid = list(itertools.product([1e-7, 1e-6, 1e-5, 1e-4], [1e-3, 1e-2, 1e-1, 1.0]))
    total = len(svr_grid) + len(bm_grid) + 4
    done = 0
    svr_rows = []
    for cq, ck, ml, mf in svr_grid:
        cfg = replace(SVRVMEConfig(), c_q=cq, c_k=ck, m_lag=ml, m_future=mf)
        svr_rows.append({"c_q": cq, "c_k": ck, "m_lag": ml, "m_future": mf, **_medians(_score(partial(SVRVME, cfg), train))})
        done += 1
        prog(done, total)
    bm_rows = []
    for qp, qsd in bm_grid:
        cfg_b = replace(BMFLCConfig(), q_p=qp, q_sdot=qsd)
        bm_rows.append({"q_p": qp, "q_sdot": qsd, **_medians(_score(partial(KFBMFLC, cfg_b), train))})
        done += 1
        prog(done, total)
    best_svr = _select(svr_rows)
    best_bm = _select(bm_rows)
    test = _signals(TRIAL_SEEDS[:8] if quick else TRIAL_SEEDS)
    svr_t = replace(
        SVRVMEConfig(), c_q=best_svr["c_q"], c_k=best_svr["c_k"], m_lag=best_svr["m_lag"], m_future=best_svr["m_future"]
    )
    bm_t = replace(BMFLCConfig(), q_p=best_bm["q_p"], q_sdot=best_bm["q_sdot"])
    results = {}
    for name, make in (
        ("svr_text_defaults", TEXT_DEFAULTS["svr"]),
        ("svr_tuned", lambda: SVRVME(svr_t)),
        ("bmflc_initial_defaults", TEXT_DEFAULTS["bmflc"]),
        ("bmflc_tuned", lambda: KFBMFLC(bm_t)),
    ):
        results[name] = _medians(_score(make, test))
        done += 1
        prog(done, total)
    results["iir"] = _medians(_score(ESTIMATORS["iir"], test))
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.scatter([r["delay_ms"] for r in svr_rows], [r["ie2"] for r in svr_rows], s=12, label="SVR-VME grid")
    ax.scatter([r["delay_ms"] for r in bm_rows], [r["ie2"] for r in bm_rows], s=12, marker="s", label="KF-BMFLC grid")
    ax.set_yscale("log")
    ax.axvline(20.0, color="k", ls=":", lw=0.8)
    ax.set_xlabel("median delay (ms), training seeds")
    ax.set_ylabel("median ∫e² dt")
    ax.legend(fontsize=8)
    p = save(fig, out_dir / "vme_tune.png")
    return {
        "experiment": "vme-tune",
        "quick": quick,
        "train_seeds": TRAIN_SEEDS[:3] if quick else TRAIN_SEEDS,
        "selection": "lowest median ∫e² with median delay ≤ 20 ms on the training seeds",
        "svr_grid": svr_rows,
        "bmflc_grid": bm_rows,
        "svr_tuned": {k: best_svr[k] for k in ("c_q", "c_k", "m_lag", "m_future")},
        "bmflc_tuned": {k: best_bm[k] for k in ("q_p", "q_sdot")},
        "test_trials": len(test),
        "results_on_49": results,
        "plots": [p],
    }
