"""``tawe experiment loop-margins``: the margins the shipped feedback leaves, per DOF, with each
way of estimating ẏ (issue #23: "say which design and why, with the phase and gain margins").

A linear, per-DOF model of the closed loop at the neutral pose, from the engine's own numbers
(the published device, nominal hand; :func:`tawe_engine.dynamics.reduced.neutral_inertia`):

- plant: M ÿ = −(b + k_d) ẏ − k_p y − k_i ∫y + u, with M the diagonal of M_ct, b the wrist's and
  the exoskeleton joints' damping seen at y (from g_ct), and the user's PID (eq. 4.15) closing
  its own loop inside the plant; zero-order hold at the cycle rate;
- IO-RAC's feedback u_fb = −c_R1 (J_wᵀJ_w + K_χ) (ẏ + K_ε y) (eq. 4.34-4.35), diagonal part;
- ẏ by the filtered difference (2nd-order Butterworth at ``rho_dot_cutoff_hz``), or by the
  extended-state observer with the applied torque (tawe_engine.estimation.rho_observer), whose
  controller from y to u is closed through the observer's own input.

Left out: the feed-forward, the adaptation and the BMFLC (they do not change the feedback loop's
poles in this linear picture), the coupling between the DOFs (M_ct is diagonal within 2 %), the
closed-chain kinematics away from neutral. The encoder noise is 1 LSB (the simulated sensor's)
at each of the two servo encoders, mapped to y through J_u. Reported per design: phase margin
and its crossover, gain margin and its frequency, |S| at the tremor frequencies (1 − |S|² is the
power reduction the feedback alone gives), the peak of |S|, and the RMS of u above 15 Hz from
the encoder noise (``u_exo_hf_rms_nm`` of ``tawe sim``, noise part).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.plotting import plt, save
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.estimation.rho_observer import eso_matrices
from tawe_engine.params import TaweParams
from tawe_engine.pipeline import DEFAULT_IORAC
from tawe_lab.scenario import UserPIDSection

__all__ = ["DESIGNS", "loop_model", "margins", "run"]

Array = NDArray[np.complex128]
DOFS = ("wfe", "rud")
FS = 250.0
S_AT_HZ = (3.5, 5.8, 8.0, 12.0)
DESIGNS: dict[str, tuple[str, float]] = {  # name: (estimator, cut-off or bandwidth in Hz)
    "difference_20hz": ("difference", 20.0),  # the shipped default
    "difference_10hz": ("difference", 10.0),
    "observer_10hz": ("observer", 10.0),
    "observer_15hz": ("observer", 15.0),
    "observer_20hz": ("observer", 20.0),
    "observer_30hz": ("observer", 30.0),
}


def loop_model(dof: int) -> dict[str, float]:
    """The per-DOF numbers of the linear model (module docstring)."""
    p = TaweParams()
    model = ControlTargetingModel(p)
    T0 = model.evaluate(np.zeros(2))
    e = np.zeros(2)
    e[dof] = 1e-4
    g_damp = (model.evaluate(np.zeros(2), e).g_ct - T0.g_ct)[dof] / 1e-4  # damping seen at y
    J_w = 0.5 * T0.J_u_exo  # the published J_w,y = 0.5 J_u,exo,y (docs/control.md)
    c = DEFAULT_IORAC
    D = c.c_r1 * (J_w.T @ J_w + np.diag(c.k_chi))[dof, dof]
    user = UserPIDSection()  # the simulated subject's PID gains (the scenario's defaults)
    lsb = 2 * math.pi / 4096
    sigma_y = lsb * float(np.linalg.norm(np.linalg.solve(T0.J_u_exo, np.eye(2))[dof]))  # two encoders → y
    return {
        "M": float(T0.M_ct[dof, dof]),
        "b": float(g_damp),
        "kp": user.kp[dof],
        "ki": user.ki[dof],
        "kd": user.kd[dof],
        "D": float(D),
        "K_eps": c.k_eps[dof],
        "sigma_y": sigma_y,
    }


def _plant(m: dict[str, float], z: Array) -> Array:
    from scipy.signal import cont2discrete  # scipy.signal costs ~2 s to import: only where used

    M = m["M"]
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-m["ki"] / M, -m["kp"] / M, -(m["b"] + m["kd"]) / M]])
    B = np.array([[0.0], [0.0], [1.0 / M]])
    C = np.array([[0.0, 1.0, 0.0]])
    Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((1, 1))), 1.0 / FS, "zoh")
    return np.array([(Cd @ np.linalg.solve(zk * np.eye(3) - Ad, Bd))[0, 0] for zk in z])


def _controller(m: dict[str, float], estimator: str, hz: float, f: NDArray[np.float64], z: Array) -> Array:
    """C(z) with u = −C(z) y (the feedback part)."""
    h = 1.0 / FS
    if estimator == "difference":
        from scipy.signal import butter, freqz

        b, a = butter(2, hz / (FS / 2))
        _, lp = freqz(b, a, worN=2 * np.pi * f * h)
        return np.asarray(m["D"] * ((1 - 1 / z) / h * lp + m["K_eps"]))
    A, B, L = eso_matrices(m["M"], h, hz)
    Cc = np.array([1.0, 0.0, 0.0])
    E = (np.eye(3) - np.outer(L, Cc)) @ A
    G = (np.eye(3) - np.outer(L, Cc)) @ B
    K = m["D"] * np.array([m["K_eps"], 1.0, 0.0])
    out = np.empty(z.size, dtype=complex)
    for k, zk in enumerate(z):  # x̂ = (I − E z⁻¹)⁻¹ (G z⁻¹ u + L y), u = −K x̂
        R = np.linalg.inv(np.eye(3) - E / zk)
        out[k] = (K @ R @ L) / (1 + (K @ R @ G) / zk)
    return out


def margins(m: dict[str, float], estimator: str, hz: float, n: int = 12000) -> dict[str, Any]:
    f = np.linspace(0.05, FS / 2 - 0.05, n)
    z = np.exp(2j * np.pi * f / FS)
    Lz = _controller(m, estimator, hz, f, z) * _plant(m, z)
    S = 1 / (1 + Lz)
    mag = np.abs(Lz)
    cross = np.where(np.diff(np.sign(mag - 1.0)) != 0)[0]
    k_c = int(cross[-1]) if cross.size else None  # the last crossover: the loop's bandwidth
    phase = np.angle(Lz)
    pc = np.where((np.diff(np.sign(np.sin(phase))) != 0) & (np.cos(phase[:-1]) < 0))[0]
    k_g = int(pc[0]) if pc.size else None
    Tn = _controller(m, estimator, hz, f, z) * S  # encoder noise → u
    psd = 2 * m["sigma_y"] ** 2 / FS
    df = f[1] - f[0]
    hf = f >= 15.0
    return {
        "crossover_hz": float(f[k_c]) if k_c is not None else None,
        "phase_margin_deg": float(180.0 + math.degrees(phase[k_c])) if k_c is not None else None,
        "gain_margin_db": float(-20 * math.log10(mag[k_g])) if k_g is not None else None,
        "phase_crossover_hz": float(f[k_g]) if k_g is not None else None,
        "abs_S": {f"{hz_:g}": float(abs(S[np.argmin(abs(f - hz_))])) for hz_ in S_AT_HZ},
        "feedback_power_reduction": {f"{hz_:g}": float(1 - abs(S[np.argmin(abs(f - hz_))]) ** 2) for hz_ in S_AT_HZ},
        "max_abs_S": float(np.max(np.abs(S))),
        "f_max_abs_S_hz": float(f[int(np.argmax(np.abs(S)))]),
        "u_noise_rms_above_15hz_nm": float(math.sqrt(np.sum(np.abs(Tn[hf]) ** 2 * psd) * df)),
        "_f": f,
        "_L": Lz,
        "_S": S,
    }


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    n = 3000 if quick else 12000
    models = {d: loop_model(j) for j, d in enumerate(DOFS)}
    results: dict[str, dict[str, Any]] = {}
    for i, (name, (est, hz)) in enumerate(DESIGNS.items()):
        results[name] = {d: margins(models[d], est, hz, n) for d in DOFS}
        prog((i + 1) / len(DESIGNS), 1.0)
    plot = _plot(out_dir, results)
    clean = {
        name: {d: {k: v for k, v in r.items() if not k.startswith("_")} for d, r in per.items()} for name, per in results.items()
    }
    return {
        "experiment": "loop-margins",
        "quick": quick,
        "model": models,
        "designs": {name: {"estimator": e, "hz": hz} for name, (e, hz) in DESIGNS.items()},
        "shipped": "difference_20hz",
        "margins": clean,
        "plots": [plot],
    }


def _plot(out_dir: Path, results: dict[str, dict[str, Any]]) -> str:
    fig, ax = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for name, per in results.items():
        r = per["wfe"]
        f = r["_f"]
        ls = "-" if name.startswith("observer") else "--"
        ax[0].semilogx(f, 20 * np.log10(np.abs(r["_L"])), ls, lw=1, label=name)
        ax[1].semilogx(f, np.degrees(np.unwrap(np.angle(r["_L"]))), ls, lw=1)
        ax[2].semilogx(f, 20 * np.log10(np.abs(r["_S"])), ls, lw=1)
    ax[0].axhline(0, color="k", lw=0.6)
    ax[0].set_ylabel("|L| (dB)")
    ax[0].legend(fontsize=7, ncol=2)
    ax[1].axhline(-180, color="k", lw=0.6)
    ax[1].set_ylabel("∠L (deg)")
    ax[2].axhline(0, color="k", lw=0.6)
    ax[2].axvspan(3.0, 6.5, color="0.9")
    ax[2].set_ylabel("|S| (dB)")
    ax[2].set_xlabel("f (Hz)")
    ax[2].set_xlim(0.5, FS / 2)
    fig.suptitle("WFE loop at the neutral pose: IO-RAC feedback with each ẏ estimator (shaded: the BMFLC band)")
    fig.tight_layout()
    return save(fig, out_dir / "loop_margins.png")
