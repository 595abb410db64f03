"""``tawe experiment arm4d``: the stationary 4-DOF exoskeleton of sec. 4.4.1 (Fig. 4.7-4.11).

(a) body 2 (link 4) unknown, no disturbance, IO-RAC with c_R1 = 4 and J_w = J_u;
(b) both bodies unknown: the identifiable combinations c_mo of eq. 4.44;
(c) with disturbance: PD, SMC and IO-RAC with the published gains (sheet §E.4).

Plant: :class:`Arm4DPlant` (RK4, 500 Hz, mass and inertia at the COM frames); controller at
250 Hz with the model of :mod:`tawe_engine.control.arm4d_model`. References and disturbances
are the published genFreqTraj signals (seeded).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.plotting import plt, save
from tawe_engine.control.arm4d_model import Arm4DControlModel
from tawe_engine.control.controllers import ControllerConfig, ModelTerms, TrackingController
from tawe_engine.dynamics.arm4d import Arm4DPlant
from tawe_engine.signals import QuasiPeriodic, quasi_periodic

__all__ = ["run"]

Array = NDArray[np.float64]
# true − estimate of the uncertain parameters (Table 4.1, sheet §E.2): (m, Ixx, Iyy, Izz)
TRUE_OFFSETS = {3: (3.796, 0.17693293475, 0.0237233265, 0.17283885575), 4: (4.5045, 0.87233067625, 0.1804653955, 1.03142397875)}


class _WithJw:
    """Wraps a model to replace its disturbance map J_w,y (IO-RAC's K_R, eq. 4.35)."""

    def __init__(self, model: Arm4DControlModel, J_w: Array) -> None:
        self.model, self.J_w = model, J_w
        self.n_q, self.n_p = model.n_q, model.n_p

    def terms(self, t: float, zeta: Array, zeta_dot: Array) -> ModelTerms:
        mt = self.model.terms(t, zeta, zeta_dot)
        return ModelTerms(mt.known, mt.J_p, mt.J_u, self.J_w)


def _reference(seed: int, f_hi: float) -> QuasiPeriodic:
    rng = np.random.default_rng(seed)
    a = np.array([0.4, 0.4, 0.2, 0.4])  # genFreqTraj amplitude 0.4, row 3 × 0.5
    return quasi_periodic(rng, [list(np.linspace(0.2, f_hi, 10))] * 4, a, normalize_peak=False)


def _run(
    ctl: TrackingController,
    model: Arm4DControlModel,
    ref: QuasiPeriodic,
    seconds: float,
    dist: QuasiPeriodic | None,
    prog: Any,
    frac: tuple[float, float],
    J_w: Array | None = None,
) -> dict[str, Array]:
    plant = Arm4DPlant(rate_hz=500.0)
    q0 = np.array(plant.params.q0)

    def r_of(t: float) -> tuple[Array, Array, Array]:
        r, rd, rdd = ref.derivatives(t)
        return q0 + r, rd, rdd

    r0 = r_of(0.0)
    plant.reset(r0[0], r0[1])
    wrap = model if J_w is None else _WithJw(model, J_w)
    n = int(seconds * 250)
    err = np.zeros((n, 4))
    u_fb = np.zeros((n, 4))
    p_hat = np.zeros((n, ctl.p_hat.size))
    for k in range(n):
        t = k / 250.0
        model.update(plant.q, plant.qd)
        r, rd, rdd = r_of(t)
        u = ctl.step(t, plant.q, plant.qd, r, rd, rdd, wrap)  # type: ignore[arg-type]
        dist_t = dist(t) if dist is not None else 0.0
        plant.set_inputs(u_act=u + dist_t)
        plant.step(2)
        err[k] = plant.q - r_of(plant.t)[0]
        u_fb[k] = ctl.last["u_fb"]
        p_hat[k] = ctl.p_hat
        if (k + 1) % 2500 == 0:
            prog(frac[0] + (frac[1] - frac[0]) * (k + 1) / n, 1.0)
    return {"err": err, "u_fb": u_fb, "p_hat": p_hat}


def _c_mo(p1: Array, p2: Array) -> Array:
    """eq. 4.44 from p_mo of body 1 (link 3) and body 2 (link 4), each [x, y, z]."""
    return np.array([p2[1] - p2[2], p1[1] + p2[2], p1[2] + p2[2]])


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    T_ab = 40.0 if quick else 300.0
    T_c = 30.0 if quick else 240.0
    # (a)
    model_a = Arm4DControlModel(uncertain=(4,))
    cfg_a = ControllerConfig(
        kind="iorac",
        k_eps=(4.0,) * 4,
        k_chi=(0.25,) * 4,
        k_smc=(1.0,) * 4,
        c_r1=4.0,
        gamma_inv=tuple(2 * np.array([1, 0.1, 0.1, 0.1, 1, 1, 1])),
    )
    res_a = _run(TrackingController(cfg_a, model_a.n_p), model_a, _reference(0, 0.4), T_ab, None, prog, (0.0, 0.3))
    p_a = res_a["p_hat"][-1]
    true4 = TRUE_OFFSETS[4]
    # (b)
    model_b = Arm4DControlModel(uncertain=(3, 4))
    gi_b = 2 * np.array([1, 0.1, 0.1, 0.1, 1, 1, 1, 1, 0.1, 0.1, 0.1, 1, 1, 1])
    cfg_b = ControllerConfig(kind="iorac", k_eps=(4.0,) * 4, k_chi=(0.25,) * 4, k_smc=(1.0,) * 4, c_r1=4.0, gamma_inv=tuple(gi_b))
    res_b = _run(TrackingController(cfg_b, model_b.n_p), model_b, _reference(1, 0.4), T_ab, None, prog, (0.3, 0.6))
    p_b = res_b["p_hat"][-1]
    c_mo_hat = _c_mo(p_b[1:4], p_b[8:11])
    c_mo_true = _c_mo(np.array(TRUE_OFFSETS[3][1:]), np.array(TRUE_OFFSETS[4][1:]))
    # (c) disturbance: genFreqTraj(4, A 1, linspace(4, 4√5, 20)) × (3, 1, 3, 1)
    dist_q = quasi_periodic(
        np.random.default_rng(2), [list(np.linspace(4.0, 4.0 * np.sqrt(5.0), 20))] * 4, [1.0] * 4, normalize_peak=False
    )
    dist_q = QuasiPeriodic(
        dist_q.freq_hz, dist_q.a * np.array([[3.0], [1.0], [3.0], [1.0]]), dist_q.b * np.array([[3.0], [1.0], [3.0], [1.0]])
    )
    gi_c = 2 * np.array([1, 0.1, 0.1, 0.1, 1, 1, 1, 1, 0.1, 0.1, 0.1, 1, 1, 1])
    k_eps4 = (4.0,) * 4
    gi = tuple(float(v) for v in gi_c)
    ctrls = {
        "pd": ControllerConfig(kind="pd", k_eps=k_eps4, k_chi=(1.0,) * 4, k_smc=(1.0,) * 4, gamma_inv=gi),  # R⁻¹ = 4 K2
        "smc": ControllerConfig(
            kind="smc", k_eps=k_eps4, k_chi=(0.25,) * 4, k_smc=(1.0, 0.5, 1.0, 0.5), c_smc=50.0, gamma_inv=gi
        ),
        "iorac": ControllerConfig(kind="iorac", k_eps=k_eps4, k_chi=(0.25,) * 4, k_smc=(1.0,) * 4, c_r1=2.0, gamma_inv=gi),
    }
    res_c: dict[str, dict[str, Array]] = {}
    for i, (name, cfg) in enumerate(ctrls.items()):
        model_c = Arm4DControlModel(uncertain=(3, 4))
        ctl = TrackingController(cfg, model_c.n_p)
        J_w = 0.4 * np.diag([3.0, 1.0, 3.0, 1.0]) if name == "iorac" else None  # J_ww = 0.4 Bᵀ diag(3,1,3,1), B = I
        res_c[name] = _run(ctl, model_c, _reference(3, 0.3), T_c, dist_q, prog, (0.6 + 0.133 * i, 0.733 + 0.133 * i), J_w)
    # plots
    t_ab = np.arange(res_a["err"].shape[0]) / 250.0
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax[0].plot(t_ab, np.degrees(res_a["err"]))
    ax[0].set_ylabel("tracking error (deg)")
    ax[1].plot(t_ab, res_a["p_hat"][:, 0] - true4[0], label="p̂_ma,2 − p_ma,2")
    for j, lab in enumerate("xyz"):
        ax[1].plot(t_ab, res_a["p_hat"][:, 1 + j] - true4[1 + j], label=f"p̂_mo,2,{lab} − p_mo,2,{lab}")
    ax[1].legend(fontsize=7)
    ax[1].set_xlabel("t (s)")
    fig.suptitle("(a) body 2 unknown, IO-RAC (cf. Fig. 4.7-4.8)")
    p1 = save(fig, out_dir / "arm4d_a.png")
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t_c = np.arange(res_c["pd"]["err"].shape[0]) / 250.0
    for name, r in res_c.items():
        ax[0].plot(t_c, np.degrees(r["err"][:, 1]), label=name, lw=0.8)
        ax[1].plot(t_c, r["u_fb"][:, 1], label=name, lw=0.8)
    ax[0].set_ylabel("joint 2 error (deg)")
    ax[1].set_ylabel("joint 2 u_fb (N·m)")
    ax[1].set_xlabel("t (s)")
    ax[0].legend(fontsize=8)
    fig.suptitle("(c) with disturbance: PD, SMC, IO-RAC (cf. Fig. 4.10-4.11)")
    p2 = save(fig, out_dir / "arm4d_c.png")

    def stats(r: dict[str, Array]) -> dict[str, list[float]]:
        half = r["err"].shape[0] // 2
        return {
            "tracking_rms_rad": [float(v) for v in np.sqrt(np.mean(r["err"][half:] ** 2, axis=0))],
            "u_fb_total_variation": [float(v) for v in np.sum(np.abs(np.diff(r["u_fb"][half:], axis=0)), axis=0)],
            "u_fb_rms": [float(v) for v in np.sqrt(np.mean(r["u_fb"][half:] ** 2, axis=0))],
        }

    return {
        "experiment": "arm4d",
        "quick": quick,
        "duration_s": {"a": T_ab, "b": T_ab, "c": T_c},
        "p_ma2_final": float(p_a[0]),
        "p_ma2_true": true4[0],
        "p_ma2_rel_err_final": float(abs(p_a[0] - true4[0]) / true4[0]),
        "p_mo2_final": [float(v) for v in p_a[1:4]],
        "p_mo2_true": list(true4[1:]),
        "a_tracking_rms_rad_second_half": stats(res_a)["tracking_rms_rad"],
        "c_mo_final": [float(v) for v in c_mo_hat],
        "c_mo_true": [float(v) for v in c_mo_true],
        "c_mo_err_final": [float(v) for v in np.abs(c_mo_hat - c_mo_true)],
        "p_ma_b_final": [float(p_b[0]), float(p_b[7])],
        "pd": stats(res_c["pd"]),
        "smc": stats(res_c["smc"]),
        "iorac": stats(res_c["iorac"]),
        "plots": [p1, p2],
    }
