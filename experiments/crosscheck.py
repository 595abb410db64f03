"""``tawe experiment crosscheck``: the same PD tracking run on two independent models
(in the spirit of Fig. 2.7, sec. 2.3.3).

* A — the constrained multibody plant (8 coordinates, 6 attachment constraints with Lagrange
  multipliers and Baumgarte stabilization; numba, :class:`TawePlant`);
* B — the control-targeting model (eq. 2.45) integrated directly in the two wrist coordinates,
  closing the chain at every RK4 stage (numpy, :class:`ControlTargetingModel`).

Both at 1 kHz RK4 with the first-RUD-then-WFE wrist, the user passive (no user PID), and the
same exoskeleton controller at 250 Hz (zero-order hold): a computed-torque PD
u_exo = J_u,exo⁻ᵀ [M_ct (r̈ − K_d ė − K_p e) + C_ct ρ̇ + g_ct], evaluated on each plant's own
state with the reduced model. The wrist angles of A and B are compared over the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from experiments.plotting import plt, save
from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, UserPIDGains
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.signals import quasi_periodic

__all__ = ["run"]

KP = 100.0  # 1/s²
KD = 20.0  # 1/s


def _controller(model: ControlTargetingModel, rho: np.ndarray, rho_dot: np.ndarray, r: tuple[np.ndarray, ...]) -> np.ndarray:
    T = model.evaluate(rho, rho_dot)
    e = rho - r[0]
    ed = rho_dot - r[1]
    f = T.M_ct @ (r[2] - KD * ed - KP * e) + T.C_ct @ rho_dot + T.g_ct
    return np.linalg.solve(T.J_u_exo.T, f)


def run(out_dir: Path, *, quick: bool = False, progress: Any = None, seed: int = 3) -> dict[str, Any]:
    duration = 3.0 if quick else 20.0
    prog = progress or (lambda d, t: None)
    rng = np.random.default_rng(seed)
    f = np.linspace(0.2, 0.4, 10)
    ref = quasi_periodic(rng, [list(f), list(f)], [0.4, 0.2])
    exc = Excitation(ref_freq_hz=ref.freq_hz, ref_a=ref.a, ref_b=ref.b)
    cfg = PlantConfig(rate_hz=1000.0, user_pid=UserPIDGains(enabled=False))
    A = TawePlant(config=cfg, excitation=exc)
    r0 = exc.reference(0.0)
    A.reset(r0[0], r0[1])
    model_A = ControlTargetingModel()
    model_B = ControlTargetingModel()  # controller model for B
    plant_B = ControlTargetingModel()  # the reduced plant itself
    dt = 1e-3
    sub = 4
    n_cycles = round(duration * 250.0)
    xb = np.concatenate([r0[0], r0[1]])

    def f_b(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        T = plant_B.evaluate(x[:2], x[2:])
        return np.concatenate([x[2:], T.accel(np.zeros(2), u)])

    t = np.zeros(n_cycles)
    rho_a = np.zeros((n_cycles, 2))
    rho_b = np.zeros((n_cycles, 2))
    r_log = np.zeros((n_cycles, 2))
    ua = np.zeros((n_cycles, 2))
    ub = np.zeros((n_cycles, 2))
    psi = np.zeros(n_cycles)
    for k in range(n_cycles):
        tk = k * sub * dt
        rk = exc.reference(tk)
        u_a = _controller(model_A, A.q[:2].copy(), A.qd[:2].copy(), rk)
        u_b = _controller(model_B, xb[:2], xb[2:], rk)
        t[k], rho_a[k], rho_b[k], r_log[k], ua[k], ub[k] = tk, A.q[:2], xb[:2], rk[0], u_a, u_b
        A.set_inputs(u_act=u_a)
        A.step(sub)
        A.evaluate()
        psi[k] = float(np.max(np.abs(A.constraint_residual)))
        for _ in range(sub):
            k1 = f_b(xb, u_b)
            k2 = f_b(xb + 0.5 * dt * k1, u_b)
            k3 = f_b(xb + 0.5 * dt * k2, u_b)
            k4 = f_b(xb + dt * k3, u_b)
            xb = xb + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (k + 1) % 25 == 0:
            prog((k + 1) / 250.0, duration)
    diff = np.degrees(np.abs(rho_a - rho_b))
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, name in enumerate(("WFE", "RUD")):
        ax[0, j].plot(t, np.degrees(r_log[:, j]), "k:", label="reference")
        ax[0, j].plot(t, np.degrees(rho_a[:, j]), label="A: constrained plant")
        ax[0, j].plot(t, np.degrees(rho_b[:, j]), "--", label="B: reduced model (eq. 2.45)")
        ax[0, j].set_ylabel(f"ρ_{name} (deg)")
        ax[1, j].plot(t, diff[:, j])
        ax[1, j].set_ylabel(f"|A − B| {name} (deg)")
        ax[1, j].set_xlabel("t (s)")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle("PD tracking on two independent models of the human-TAWE system (cf. Fig. 2.7)")
    p1 = save(fig, out_dir / "crosscheck_tracking.png")
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.2))
    ax[0].plot(t, np.degrees(np.linalg.norm(rho_a, axis=1)), label="A")
    ax[0].plot(t, np.degrees(np.linalg.norm(rho_b, axis=1)), "--", label="B")
    ax[0].set_ylabel("‖ρ‖ (deg)")
    ax[1].plot(t, np.linalg.norm(ua, axis=1), label="A")
    ax[1].plot(t, np.linalg.norm(ub, axis=1), "--", label="B")
    ax[1].set_ylabel("‖u_exo‖ (N·m)")
    for a in ax:
        a.set_xlabel("t (s)")
        a.legend(fontsize=8)
    p2 = save(fig, out_dir / "crosscheck_norms.png")
    return {
        "experiment": "crosscheck",
        "quick": quick,
        "duration_s": duration,
        "wrist_model": "frtw",
        "max_abs_diff_deg": {"wfe": float(diff[:, 0].max()), "rud": float(diff[:, 1].max())},
        "rms_diff_deg": {"wfe": float(np.sqrt(np.mean(diff[:, 0] ** 2))), "rud": float(np.sqrt(np.mean(diff[:, 1] ** 2)))},
        "tracking_rms_deg_constrained": {
            "wfe": float(np.degrees(np.sqrt(np.mean((rho_a[:, 0] - r_log[:, 0]) ** 2)))),
            "rud": float(np.degrees(np.sqrt(np.mean((rho_a[:, 1] - r_log[:, 1]) ** 2)))),
        },
        "max_abs_u_exo_diff_nm": float(np.max(np.abs(ua - ub))),
        "max_abs_u_exo_nm": float(np.max(np.abs(ua))),
        "max_constraint_residual": float(psi.max()),
        "plots": [p1, p2],
    }
