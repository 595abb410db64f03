"""A linear, per-DOF model of the engine's closed loop at the neutral pose: its poles, its
sensitivity and its margins (issue #23), for the shaped feedback's check and the loop studies.

Per DOF, at the cycle rate f_s (h = 1/f_s), with the torque held over each cycle (zero-order hold):

- plant: M ÿ = −(b + k_d) ẏ − k_p y − k_i ∫y + u + d, M the diagonal of M_ct, b the damping the
  model sees at y (the wrist's and the exoskeleton joints', from g_ct), the user's PID (eq. 4.15;
  the engine does not know the user's: its check assumes the published simulation's subject,
  :data:`NOMINAL_USER_PID`, which the simulated subject also defaults to), d a torque (the tremor);
- ẏ by the filtered difference (difference over one cycle, 2nd-order Butterworth in transposed
  direct form II, as the pipeline) or by the extended-state observer with the torque of the
  last cycle (tawe_engine.estimation.rho_observer); χ = ẏ + K_ε y (eq. 4.19, r = 0);
- the feedback u_fb = −D F(z) χ with D = c_R1 (J_wᵀJ_w + K_χ) (IO-RAC, eq. 4.34-4.35, the
  diagonal; K_χ for PD, K_χ + K_SMC c_SMC / 2 for SMC about χ = 0) and F the feedback shaping
  (tawe_engine.control.feedback_shaping; 1 when unshaped);
- optionally the BMFLC term, which is linear and time-invariant from χ to its torque: with the
  update a ← a − hΓ sin(ωt + φ) χ, b ← b − hΓ cos(ωt + φ) χ after the output
  a sin ωt + b cos ωt (eq. 4.40-4.41, 4.36b and the phase compensation φ of controllers.py),

      u_g,n = −hΓ Σ_{m<n} cos(ω (n − m) h − φ) χ_m,

  a resonator at ω per frequency: two states w ← R(ωh)(w + [χ, 0]), u_g = −hΓ (cos φ w₁ + sin φ w₂).
  (The box on the amplitudes and the leakage are left out: they are off or inactive in small signal.)

Left out: the feed-forward and the model parameters' adaptation (they do not move the feedback
loop's poles in this picture), the coupling between the DOFs (M_ct is diagonal within 2 %), the
closed chain away from neutral.

:func:`closed_loop` builds the state space (A (n_x, n_x), B (n_x, 2), C (3, n_x), D (3, 2)), inputs
[d, encoder noise at y], outputs [y, u, χ]; :func:`analyse` its spectral radius, the sensitivity
S = y/(P d) and the loop L = 1/S − 1, with the crossover, phase and gain margins, |S| at given
frequencies and the noise torque above 15 Hz; :func:`check_shaped_feedback` refuses a shaped
feedback that leaves the nominal loop unstable or with less than 3 dB of gain margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.control.controllers import ControllerConfig, shaping_config
from tawe_engine.control.feedback_shaping import FeedbackShapingConfig, peaking_biquad
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.errors import ConfigError
from tawe_engine.estimation.lowpass import butterworth
from tawe_engine.estimation.rho_observer import eso_matrices

__all__ = [
    "NOMINAL_USER_PID",
    "BmflcTerm",
    "DofLoop",
    "analyse",
    "check_shaped_feedback",
    "closed_loop",
    "dof_loops",
]

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]
MIN_GAIN_MARGIN_DB = 3.0
# the published simulation's hypothetical user PID (eq. 4.15) per DOF [wfe, rud]: k_p (N·m/rad),
# k_i (N·m/(rad·s)), k_d (N·m·s/rad); the simulated subject's default (tawe_lab.scenario)
NOMINAL_USER_PID: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = ((5.0, 5.0), (10.0, 10.0), (0.2, 0.2))


@dataclass(frozen=True)
class DofLoop:
    """One DOF's numbers (module docstring): M (kg·m²), b and D (N·m·s/rad), K_ε (1/s), the user's PID."""

    inertia: float
    damping: float
    feedback: float
    k_eps: float
    user_kp: float = 0.0
    user_ki: float = 0.0
    user_kd: float = 0.0


@dataclass(frozen=True)
class BmflcTerm:
    """One DOF's BMFLC: frequencies (N,) Hz, Γ⁻¹ (N,), phase φ (N,) rad."""

    freqs_hz: tuple[float, ...]
    gamma: tuple[float, ...]
    phase: tuple[float, ...]


def _zoh(A: Array, B: Array, h: float) -> tuple[Array, Array]:
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A * h, B * h
    E = expm(M)
    return E[:n, :n], E[:n, n]


def closed_loop(
    loop: DofLoop,
    rate_hz: float,
    estimator: str = "difference",
    hz: float = 20.0,
    shaping: FeedbackShapingConfig | None = None,
    bmflc: BmflcTerm | None = None,
    *,
    feedback_on: bool = True,
) -> tuple[Array, Array, Array, Array]:
    """The state space of the loop (module docstring). ``feedback_on=False``: the plant alone."""
    h = 1.0 / rate_hz
    M = loop.inertia
    # plant states [y, ẏ] and, with the user's integral gain, ∫y
    Ac = np.array([[0.0, 1.0], [-loop.user_kp / M, -(loop.damping + loop.user_kd) / M]])
    Bc = np.array([0.0, 1.0 / M])
    if loop.user_ki:
        Ac = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-loop.user_ki / M, *Ac[1]]])
        Bc = np.array([0.0, 0.0, 1.0 / M])
    Ad, Bd = _zoh(Ac, Bc, h)
    n_p = Ad.shape[0]
    iy = n_p - 2  # where y sits
    n_est = 4 if estimator == "observer" else 3
    n_sh = 2 if shaping is not None and not shaping.identity else 0
    n_g = 2 * len(bmflc.freqs_hz) if bmflc is not None else 0
    nx = n_p + n_est + n_sh + n_g
    # every quantity is a row over [X (nx,), d, n]: its value is row @ [X; d; n]
    e = np.eye(nx + 2)
    nxt = np.zeros((nx, nx + 2))  # the next state's rows
    y_meas = e[iy] + e[nx + 1]
    o = n_p
    if estimator == "observer":
        A, B, L = eso_matrices(M, h, hz)
        x_prev = e[o : o + 3]
        u_prev = e[o + 3]
        x_minus = A @ x_prev + np.outer(B, u_prev)
        x_hat = x_minus + np.outer(L, y_meas - x_minus[0])
        chi = loop.k_eps * x_hat[0] + x_hat[1]
        nxt[o : o + 3] = x_hat
    elif estimator == "difference":
        b, a = butterworth(2, hz / (rate_hz / 2.0))
        raw = (y_meas - e[o]) / h
        z0, z1 = e[o + 1], e[o + 2]
        yd = b[0] * raw + z0
        chi = yd + loop.k_eps * y_meas
        nxt[o] = y_meas
        nxt[o + 1] = b[1] * raw - a[1] * yd + z1
        nxt[o + 2] = b[2] * raw - a[2] * yd
    else:
        raise ValueError(f"unknown estimator {estimator!r}")
    o += n_est
    chi_fb = chi
    if n_sh:
        assert shaping is not None
        bs, as_ = peaking_biquad(rate_hz, shaping.peak_hz, shaping.peak_q, shaping.peak_gain_db)
        bs = shaping.gain * bs
        chi_fb = bs[0] * chi + e[o]
        nxt[o] = bs[1] * chi - as_[1] * chi_fb + e[o + 1]
        nxt[o + 1] = bs[2] * chi - as_[2] * chi_fb
        o += 2
    u = -loop.feedback * chi_fb if feedback_on else np.zeros(nx + 2)
    if bmflc is not None:
        for k, (f_k, g_k, p_k) in enumerate(zip(bmflc.freqs_hz, bmflc.gamma, bmflc.phase)):
            w1, w2 = e[o + 2 * k], e[o + 2 * k + 1]
            u = u - h * g_k * (math.cos(p_k) * w1 + math.sin(p_k) * w2)
            c, s = math.cos(2 * math.pi * f_k * h), math.sin(2 * math.pi * f_k * h)
            nxt[o + 2 * k] = c * (w1 + chi) - s * w2
            nxt[o + 2 * k + 1] = s * (w1 + chi) + c * w2
    if estimator == "observer":
        nxt[n_p + 3] = u  # u of this cycle: what the observer predicts with next cycle
    nxt[0:n_p] = Ad @ e[0:n_p] + np.outer(Bd, u + e[nx])
    out = np.vstack([e[iy], u, chi])
    return nxt[:, :nx], nxt[:, nx:], out[:, :nx], out[:, nx:]


def frequency_response(sys: tuple[Array, Array, Array, Array], f_hz: Array, rate_hz: float) -> CArray:
    """(m, 3, 2): outputs [y, u, χ] over inputs [d, n] at each frequency."""
    A, B, C, D = sys
    z = np.exp(2j * math.pi * np.asarray(f_hz, dtype=float) / rate_hz)
    X = np.linalg.solve(z[:, None, None] * np.eye(A.shape[0]) - A, np.broadcast_to(B, (z.size, *B.shape)))
    return np.asarray(C @ X + D)


def analyse(
    loop: DofLoop,
    rate_hz: float,
    estimator: str = "difference",
    hz: float = 20.0,
    shaping: FeedbackShapingConfig | None = None,
    bmflc: BmflcTerm | None = None,
    *,
    sigma_y: float = 0.0,
    at_hz: tuple[float, ...] = (3.5, 5.8, 8.0, 12.0),
    n: int = 6000,
) -> dict[str, Any]:
    """The loop's numbers (module docstring). ``sigma_y``: the encoder noise's standard
    deviation at y (rad, white at the cycle rate) for the noise torque above 15 Hz. Keys starting
    with "_" hold the arrays (f, L, S)."""
    sys = closed_loop(loop, rate_hz, estimator, hz, shaping, bmflc)
    radius = float(np.max(np.abs(np.linalg.eigvals(sys[0]))))
    f = np.linspace(0.05, rate_hz / 2 - 0.05, n)
    R = frequency_response(sys, f, rate_hz)
    P = frequency_response(closed_loop(loop, rate_hz, estimator, hz, feedback_on=False), f, rate_hz)[:, 0, 0]
    S = R[:, 0, 0] / P
    L = 1.0 / S - 1.0
    mag, phase = np.abs(L), np.angle(L)
    cross = np.where(np.diff(np.sign(mag - 1.0)) != 0)[0]
    k_c = int(cross[-1]) if cross.size else None  # the last crossover: the loop's bandwidth
    pc = np.where((np.diff(np.sign(np.sin(phase))) != 0) & (np.cos(phase[:-1]) < 0))[0]
    pc = pc[mag[pc] < 1.0]  # the gain-increase margin (a crossing above |L| = 1 only reduces gain safely)
    k_g = int(pc[np.argmax(mag[pc])]) if pc.size else None  # the −180° crossing nearest to −1
    df = f[1] - f[0]
    hf = f >= 15.0
    noise = math.sqrt(float(np.sum(np.abs(R[hf, 1, 1]) ** 2)) * 2 * sigma_y**2 / rate_hz * df)
    return {
        "stable": radius < 1.0,
        "spectral_radius": radius,
        "crossover_hz": float(f[k_c]) if k_c is not None else None,
        "phase_margin_deg": float(180.0 + math.degrees(phase[k_c])) if k_c is not None else None,
        "gain_margin_db": float(-20 * math.log10(mag[k_g])) if k_g is not None else None,
        "phase_crossover_hz": float(f[k_g]) if k_g is not None else None,
        "abs_S": {f"{x:g}": float(abs(S[np.argmin(abs(f - x))])) for x in at_hz},
        "feedback_power_reduction": {f"{x:g}": float(1 - abs(S[np.argmin(abs(f - x))]) ** 2) for x in at_hz},
        "max_abs_S": float(np.max(np.abs(S))),
        "f_max_abs_S_hz": float(f[int(np.argmax(np.abs(S)))]),
        "u_noise_rms_above_15hz_nm": noise,
        "_f": f,
        "_L": L,
        "_S": S,
    }


def dof_loops(params: Any, wrist: Any, control: ControllerConfig, user: Any = NOMINAL_USER_PID) -> list[DofLoop]:
    """The loops of the engine's own model (params: TaweParams, wrist: WristModel) with the
    controller ``control`` at ρ = 0; ``user``: the user's (k_p, k_i, k_d), each per DOF, or None."""
    model = ControlTargetingModel(params, wrist)
    T0 = model.evaluate(np.zeros(2))
    J_w = 0.5 * T0.J_u_exo  # the published J_w,y = 0.5 J_u,exo,y (tawe_model.py)
    out = []
    for i in range(2):
        v = np.zeros(2)
        v[i] = 1e-4
        damping = float((model.evaluate(np.zeros(2), v).g_ct - T0.g_ct)[i] / 1e-4)
        if control.kind == "iorac":
            D = control.c_r1 * ((J_w.T @ J_w)[i, i] + control.k_chi[i])
        elif control.kind == "smc":
            D = control.k_chi[i] + 0.5 * control.k_smc[i] * control.c_smc
        else:
            D = control.k_chi[i]
        kp, ki, kd = (float(user[0][i]), float(user[1][i]), float(user[2][i])) if user is not None else (0.0, 0.0, 0.0)
        out.append(DofLoop(float(T0.M_ct[i, i]), damping, float(D), float(control.k_eps[i]), kp, ki, kd))
    return out


def check_shaped_feedback(params: Any, wrist: Any, control: ControllerConfig, estimator: str, hz: float) -> None:
    """Refuse a shaped feedback whose nominal loop (the engine's model, the nominal user) is
    unstable or keeps less than 3 dB of gain margin on either DOF (ConfigError on
    controller.fb_peak_gain_db). The text's unshaped loop keeps 3.4 dB there."""
    shaping = shaping_config(control)
    if shaping.identity or control.kind == "transparent":
        return
    for name, loop in zip(("wfe", "rud"), dof_loops(params, wrist, control)):
        r = analyse(loop, 1.0 / control.dt, estimator, hz, shaping, n=3000)
        gm = r["gain_margin_db"]
        if not r["stable"] or (gm is not None and gm < MIN_GAIN_MARGIN_DB):
            why = "unstable" if not r["stable"] else f"a gain margin of {gm:.1f} dB at {r['phase_crossover_hz']:.1f} Hz"
            raise ConfigError(
                f"this feedback shaping leaves the {name} loop {why} on the nominal model (at least"
                f" {MIN_GAIN_MARGIN_DB:g} dB needed; tawe experiment loop-margins, docs/control.md)",
                field="controller.fb_peak_gain_db",
            )
