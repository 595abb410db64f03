"""``tawe experiment plant-checks``: the structural checks of the dynamics, as figures.

For every wrist model: energy drift of the unforced, undamped plant swinging about its hanging
equilibrium; the largest constraint residual; agreement of the plant's accelerations with the
control-targeting model; min eigenvalue of M_ct; the skew-symmetry defect of Ṁ_ct − 2C_ct.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.plotting import plt, save
from tawe_engine.dynamics.plant import PlantConfig, TawePlant, UserPIDGains
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

__all__ = ["run"]

KINDS = ("frtw", "fwtr", "wrwr", "ellipsoidal")
NO_PID = PlantConfig(user_pid=UserPIDGains(enabled=False))


def _energy(kind: str, seconds: float) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    w = WristModel(kind)
    settle = TawePlant(wrist=w, config=NO_PID)
    settle.reset([0.0, 0.0])
    settle.step(4000)
    plant = TawePlant(TaweParams(b_wrist=0.0, b_exo=0.0), w, config=NO_PID)
    plant.reset(settle.q[:2].copy(), [1.0, 0.5])
    T0, V0 = plant.energy()
    n = int(seconds * 100)
    t = np.zeros(n)
    e = np.zeros(n)
    psi = 0.0
    for k in range(n):
        plant.step(10)
        T, V = plant.energy()
        t[k], e[k] = plant.t, T + V - (T0 + V0)
        psi = max(psi, float(np.max(np.abs(plant.constraint_residual))))
    return {"kinetic_energy_j": T0, "max_abs_energy_drift_j": float(np.max(np.abs(e))), "max_constraint_residual": psi}, t, e


def _structure(kind: str, rng: np.random.Generator) -> dict[str, float]:
    w = WristModel(kind)
    model = ControlTargetingModel(wrist=w)
    plant = TawePlant(wrist=w, config=NO_PID)
    acc_err = 0.0
    skew = 0.0
    min_eig = np.inf
    for _ in range(10):
        rho = rng.uniform([-1.0, -0.6], [1.0, 0.4])
        rd = rng.uniform(-2.0, 2.0, 2)
        ue, uw = rng.uniform(-1.0, 1.0, 2), rng.uniform(-0.5, 0.5, 2)
        T = model.evaluate(rho, rd)
        plant.reset(rho, rd)
        plant.set_inputs(u_act=ue, u_wrist=uw)
        a_plant = plant.evaluate()[8:10]
        a_red = T.accel(uw, ue)
        acc_err = max(acc_err, float(np.max(np.abs(a_plant - a_red)) / max(1.0, np.max(np.abs(a_red)))))
        eps = 1e-6
        Md = (model.evaluate(rho + eps * rd, rd).M_ct - model.evaluate(rho - eps * rd, rd).M_ct) / (2 * eps)
        N = Md - 2.0 * T.C_ct
        skew = max(skew, float(np.max(np.abs(N + N.T)) / max(1e-12, np.max(np.abs(Md)))))
        min_eig = min(min_eig, float(np.linalg.eigvalsh(T.M_ct).min()))
    return {"max_rel_accel_diff_plant_vs_reduced": acc_err, "max_rel_skew_defect": skew, "min_eig_M_ct": min_eig}


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    seconds = 2.0 if quick else 10.0
    prog = progress or (lambda d, t: None)
    rng = np.random.default_rng(0)
    models: dict[str, Any] = {}
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, kind in enumerate(KINDS):
        energy, t, e = _energy(kind, seconds)
        models[kind] = {**energy, **_structure(kind, rng)}
        ax.plot(t, e * 1e9, label=kind)
        prog(i + 1, len(KINDS))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("E(t) − E(0)  (nJ)")
    ax.set_title("Energy of the unforced, undamped constrained plant (RK4, 1 kHz)")
    ax.legend(fontsize=8)
    png = save(fig, out_dir / "plant_energy.png")
    return {"experiment": "plant-checks", "quick": quick, "duration_s": seconds, "models": models, "plots": [png]}
