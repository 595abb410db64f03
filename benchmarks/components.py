"""The component benchmarks (``tawe bench sim | wki | vme | control``): each returns a JSON-ready
dict with the machine facts."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from experiments.wki_data import D_A1, D_A2, XI_A1, make_motion
from tawe_engine import geometry as geo
from tawe_engine.control.controllers import ControllerConfig, TrackingController
from tawe_engine.control.tawe_model import TaweControlModel
from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent
from tawe_engine.dynamics.reduced import ControlTargetingModel
from tawe_engine.estimation.lowpass import LowPassConfig
from tawe_engine.estimation.svr_vme import SVRVME
from tawe_engine.estimation.vme import DEFAULT_SVR, IIRVME, KFBMFLC, BMFLCConfig
from tawe_engine.estimation.wki import WKIConfig, WKIReference, WristKinematicsIdentifier
from tawe_engine.estimation.wki_model import wki_observe, wki_predict_kappa
from tawe_engine.signals import quasi_periodic, synth_tremor_signal
from tawe_lab.machine import machine_info, pin_one_core

__all__ = ["bench_control", "bench_sim", "bench_vme", "bench_wki"]


def _baseline_reduced_numpy(exc: Excitation, seconds: float) -> float:
    """Real-time factor of the straightforward numpy path: the reduced model, closing the
    chain at every RK4 stage (the cross-check's plant B), with the same user PID and tremor."""
    model = ControlTargetingModel()
    g = PlantConfig().user_pid
    kp, ki, kd = (np.asarray(v) for v in (g.kp, g.ki, g.kd))
    r0, rd0, _ = exc.reference(0.0)
    x = np.concatenate([r0, rd0, np.zeros(2)])
    dt = 1e-3

    def f(t: float, x: np.ndarray) -> np.ndarray:
        r, rd, _ = exc.reference(t)
        tau = np.zeros(2)
        for c in exc.tremor:
            tau[c.dof] += c.amplitude_nm * np.sin(2 * np.pi * c.freq_hz * t + c.phase_rad)
        u = -kp * (x[:2] - r) - ki * x[4:] - kd * (x[2:4] - rd) + tau
        T = model.evaluate(x[:2], x[2:4])
        return np.concatenate([x[2:4], T.accel(u, np.zeros(2)), x[:2] - r])

    n = int(seconds / dt)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return (n * dt) / (time.perf_counter() - t0)


def bench_sim(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Real-time factor of the constrained plant alone: 1 kHz RK4, user PID on, exoskeleton
    unpowered, voluntary motion plus 4-5 Hz tremor, stepped 4 plant steps per 250 Hz cycle.
    The median of three 20 s runs (one with ``quick``) is reported."""
    core = pin_one_core()
    seconds = 5.0 if quick else 20.0
    rng = np.random.default_rng(0)
    f = np.linspace(0.2, 0.4, 5)
    ref = quasi_periodic(rng, [list(f), list(f)], [0.4, 0.2])
    exc = Excitation(
        ref_freq_hz=ref.freq_hz,
        ref_a=ref.a,
        ref_b=ref.b,
        tremor=(TremorComponent(0, 5.0, 0.15), TremorComponent(1, 4.0, 0.1)),
    )
    pl = TawePlant(config=PlantConfig(rate_hz=1000.0), excitation=exc)
    r0, rd0, _ = exc.reference(0.0)
    pl.reset(r0, rd0)
    pl.step(4)  # compile / load the kernels outside the timed region
    repeats = 1 if quick else 3
    n_cycles = int(seconds * 250)
    prog = progress or (lambda d, t: None)
    rtfs = []
    for rep in range(repeats):
        pl.reset(r0, rd0)
        t0 = time.perf_counter()
        for k in range(n_cycles):
            pl.step(4)
            if (k + 1) % 250 == 0:
                prog(rep * seconds + (k + 1) / 250.0, repeats * seconds)
        rtfs.append(n_cycles * 4 * pl.dt / (time.perf_counter() - t0))
    rtf = float(np.median(rtfs))
    sim_s = n_cycles * 4 * pl.dt
    wall = sim_s / rtf
    base_rtf = _baseline_reduced_numpy(exc, 0.1 if quick else 0.5)
    return {
        "bench": "sim",
        "what": "constrained TAWE plant alone, RK4 1 kHz, user PID on, exoskeleton unpowered",
        "sim_seconds": sim_s,
        "wall_seconds": wall,
        "repeats": repeats,
        "realtime_factor": rtf,
        "realtime_factor_runs": rtfs,
        "us_per_plant_step": wall / (n_cycles * 4) * 1e6,
        "goal_realtime_factor": 20.0,
        "baseline": "numpy control-targeting model (eq. 2.45) integrated directly, same RK4 and inputs",
        "baseline_realtime_factor": base_rtf,
        "speedup_vs_baseline": rtf / base_rtf,
        "pinned_core": core,
        "machine": machine_info(),
    }


def _wki_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noisy FRTW motion for timing (vectorized synthesis, reference model of eq. 3.34-3.36)."""

    rng = np.random.default_rng(seed)
    rho = make_motion(rng, min(n, 30000))
    reps = int(np.ceil(n / rho.shape[0]))
    rho = np.tile(rho, (reps, 1))[:n]
    a, c = rho[:, 0], rho[:, 1]
    qz = np.stack([np.cos(c / 2), 0 * c, 0 * c, np.sin(c / 2)], 1)
    qx = np.stack([np.cos(a / 2), np.sin(a / 2), 0 * a, 0 * a], 1)
    qw = geo.quat_mul(qz, qx)
    xi = geo.quat_mul(np.broadcast_to(XI_A1, qw.shape), qw)
    Ra1 = geo.quat_to_matrix(XI_A1)
    Rw = np.stack([geo.rot_z(ci) @ geo.rot_x(ai) for ai, ci in zip(a[:30000], c[:30000])])
    Rw = np.tile(Rw, (reps, 1, 1))[:n]
    d = D_A1 + (Ra1 @ (Rw @ D_A2).T).T
    xi = xi + rng.normal(0.0, 1e-3, xi.shape)
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    d = d + rng.normal(0.0, 2e-4, d.shape)
    return xi, d


def bench_wki(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Steps/s of the WKI (full model, SP-EKF) against a straightforward filterpy EKF with
    finite-difference Jacobians, in the same run; and the covariance after many steps."""
    from filterpy.kalman import ExtendedKalmanFilter

    core = pin_one_core()
    prog = progress or (lambda d, t: None)
    n_long = 20000 if quick else 1_000_000
    xi, d = _wki_data(n_long, 0)
    cfg = WKIConfig()  # the defaults: full model, SP-EKF, the text's start
    fast = WristKinematicsIdentifier(cfg)
    for k in range(200):
        fast.step(xi[k], d[k])
    n_timed = 5000 if quick else 30000
    t0 = time.perf_counter()
    for k in range(200, 200 + n_timed):
        fast.step(xi[k], d[k])
    fast_rate = n_timed / (time.perf_counter() - t0)
    prog(1, 4)
    # the plain dense form with exact Jacobians (filterpy update)
    ref = WKIReference(cfg)
    n_ref = 200 if quick else 1000
    t0 = time.perf_counter()
    for k in range(n_ref):
        ref.step(xi[k], d[k])
    ref_rate = n_ref / (time.perf_counter() - t0)
    prog(2, 4)
    # baseline: filterpy EKF, the same model but finite-difference Jacobians of f and h
    L = cfg.layout
    ekf = ExtendedKalmanFilter(dim_x=L.n, dim_z=cfg.n_obs)
    x0, P0 = cfg.initial_state()
    ekf.x, ekf.P, ekf.R = x0.reshape(-1, 1), P0, np.diag(cfg.r_diag())
    lay, sp = L.ints(), cfg.sparse_weights()

    def f(x: np.ndarray, q: np.ndarray) -> np.ndarray:
        out = x.copy()
        kap = np.empty(3)
        wki_predict_kappa(x[0:4], q, kap, np.empty((3, 4)), np.empty((3, 4)))
        out[L.i_kappa : L.i_kappa + 3] = kap
        out[L.i_int : L.i_int + 3] = x[L.i_int : L.i_int + 3] + cfg.c_int * kap
        return out

    def hfun(x: np.ndarray, dd: np.ndarray) -> np.ndarray:
        h = np.zeros(cfg.n_obs)
        wki_observe(np.ascontiguousarray(x), dd, lay, *sp, cfg.c_sp, cfg.c_sp0, cfg.sparsity, h, np.zeros((cfg.n_obs, L.n)))
        return h

    def fd_jac(fun: Any, x: np.ndarray, m: int) -> np.ndarray:
        J = np.zeros((m, x.size))
        for i in range(x.size):
            e = np.zeros(x.size)
            e[i] = 1e-7
            J[:, i] = (fun(x + e) - fun(x - e)) / 2e-7
        return J

    Qd = np.diag(cfg.q_params())
    n_base = 20 if quick else 100
    t0 = time.perf_counter()
    for k in range(n_base):
        x = ekf.x[:, 0]
        qk = xi[k].copy()
        F = fd_jac(lambda z, qk=qk: f(z, qk), x, L.n)
        Fw = fd_jac(lambda qq, x=x: f(x, qq), qk, L.n)
        ekf.x = f(x, xi[k]).reshape(-1, 1)
        ekf.P = F @ ekf.P @ F.T + cfg.q_input * Fw @ Fw.T + Qd
        dk = d[k]
        ekf.update(
            np.zeros((cfg.n_obs, 1)),
            lambda z, dk=dk: fd_jac(lambda zz: hfun(zz, dk), z[:, 0], cfg.n_obs),
            lambda z, dk=dk: hfun(z[:, 0], dk).reshape(-1, 1),
        )
    base_rate = n_base / (time.perf_counter() - t0)
    prog(3, 4)
    # long run: the covariance stays symmetric positive definite
    long = WristKinematicsIdentifier(cfg)
    for k in range(n_long):
        long.step(xi[k], d[k])
        if (k + 1) % 50000 == 0:
            prog(3 + (k + 1) / n_long, 4)
    eig = np.linalg.eigvalsh(long.P)
    return {
        "bench": "wki",
        "what": "WKI full model (FLC order 2, 119 states), SP-EKF, one step = predict + 9 pseudo-observations",
        "n_states": L.n,
        "steps_per_s": fast_rate,
        "us_per_step": 1e6 / fast_rate,
        "reference_dense_filterpy_steps_per_s": ref_rate,
        "ratio_vs_reference_dense_filterpy": fast_rate / ref_rate,  # the same filter, exact Jacobians: the fair comparison
        "baseline": "filterpy ExtendedKalmanFilter with central-difference Jacobians of f and h",
        "baseline_steps_per_s": base_rate,
        "ratio_vs_baseline": fast_rate / base_rate,
        "goal_steps_per_s": 3000.0,
        "long_run_steps": n_long,
        "long_run_rejected_steps": long.rejected,
        "long_run_covariance_spd": bool(long.covariance_is_spd()),
        "long_run_min_eig_P": float(eig.min()),
        "long_run_max_eig_P": float(eig.max()),
        "pinned_core": core,
        "machine": machine_info(),
    }


class DirectSVR:
    """The straightforward SVR-VME baseline: the same training pairs as :class:`SVRVME` (its
    feature windows, low-pass targets, slots and staggering), the Gram matrix kept up to date one
    kernel row per new pair, and the bordered system (eq. 5.14) solved with LAPACK at every
    training update — no recursive inverse. One channel. Its estimates equal SVRVME's to round-off
    (tests/benchmarks/test_components.py), so the speed-up compares two ways to the same numbers."""

    def __init__(self, config: Any) -> None:
        self.svr = SVRVME(config)  # its windows, targets and bookkeeping; its solver is not used
        self.config = config
        m = config.m_vol
        self.A = np.zeros((m, m))
        self.theta = np.zeros(m)
        self.b = 0.0
        self._c_k2 = config.c_k**2

    def step(self, mu: float) -> float:
        sv, cfg, ch = self.svr, self.config, self.svr._ch[0]
        x = np.array([mu], dtype=np.float64)
        r = sv._lpf.step(x)
        ch.hist[1:] = ch.hist[:-1]
        ch.hist[0] = x[0]
        ch.valid_run += 1
        if ch.valid_run >= cfg.m_lag + cfg.m_future + 1 and sv.k % cfg.update_every == 0:
            feat = ch.hist[cfg.m_future : cfg.m_future + cfg.m_lag + 1]
            slot = ch.next_slot
            ch.active[slot] = False
            kv = np.zeros(cfg.m_vol)
            act = np.flatnonzero(ch.active)
            if act.size:
                kv[act] = np.exp(-np.sum((ch.feats[act] - feat) ** 2, axis=1) / self._c_k2)
            self.A[:, slot] = kv
            self.A[slot, :] = kv
            self.A[slot, slot] = 1.0 + cfg.c_q
            ch.feats[slot] = feat
            ch.targ[slot] = float(r[0])
            ch.active[slot] = True
            ch.next_slot = (slot + 1) % cfg.m_vol
            ch.updates += 1
            idx = np.flatnonzero(ch.active)
            n = idx.size
            Pi = np.empty((n + 1, n + 1))
            Pi[:n, :n] = self.A[np.ix_(idx, idx)]
            Pi[:n, n] = 1.0
            Pi[n, :n] = 1.0
            Pi[n, n] = 0.0
            sol = np.linalg.solve(Pi, np.concatenate([ch.targ[idx], [0.0]]))
            self.theta[:] = 0.0
            self.theta[idx] = sol[:n]
            self.b = float(sol[n])
        if ch.valid_run >= cfg.m_lag + 1 and ch.updates > 0:
            act = np.flatnonzero(ch.active)
            k = np.exp(-np.sum((ch.feats[act] - ch.hist[: cfg.m_lag + 1]) ** 2, axis=1) / self._c_k2)
            est = float(self.b + self.theta[act] @ k)
        else:
            est = float(r[0])
        sv.k += 1
        return est


def bench_vme(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Per-sample cost of the voluntary-movement estimators at 100 Hz on one channel, after
    warm-up: SVR-VME (m_vol = 200, recursive), the same estimates by a direct solve per training
    update (:class:`DirectSVR`: the maintained Gram, LAPACK),
    KF-BMFLC (3-13 Hz at 0.1 Hz: 204 states) and the IIR."""

    core = pin_one_core()
    prog = progress or (lambda d, t: None)
    mu, _, _ = synth_tremor_signal(np.random.default_rng(0), duration_s=30.0)
    n_warm = 800
    n = 500 if quick else 2000

    def per_sample_us(step: Any, samples: np.ndarray) -> float:
        t0 = time.perf_counter()
        for m in samples:
            step(m)
        return (time.perf_counter() - t0) / samples.size * 1e6

    svr = SVRVME(DEFAULT_SVR)
    for m in mu[:n_warm]:
        svr.step(m)
    svr_us = per_sample_us(svr.step, mu[n_warm : n_warm + n])
    prog(1, 4)

    direct = DirectSVR(DEFAULT_SVR)
    for m in mu[:n_warm]:
        direct.step(m)
    n_d = 200 if quick else 1000
    direct_us = per_sample_us(direct.step, mu[n_warm : n_warm + n_d])
    prog(2, 4)
    bm = KFBMFLC(BMFLCConfig())
    for m in mu[:n_warm]:
        bm.step(m)
    bm_us = per_sample_us(bm.step, mu[n_warm : n_warm + n])
    iir = IIRVME(LowPassConfig().fs)
    iir_us = per_sample_us(iir.step, mu[n_warm : n_warm + n])
    prog(4, 4)
    return {
        "bench": "vme",
        "what": "µs per sample at 100 Hz, one channel; SVR trains every 2nd sample",
        "svr_step_us": svr_us,
        "svr_direct_step_us": direct_us,
        "svr_speedup_vs_direct": direct_us / svr_us,
        "direct_baseline": "the same training pairs and Gram matrix kept up to date (one kernel row per pair),"
        " the bordered system (eq. 5.14) solved by LAPACK (numpy.linalg.solve) at every training update",
        "svr_m_vol": DEFAULT_SVR.m_vol,
        "svr_condition_number": svr.condition_number(),
        "bmflc_step_us": bm_us,
        "bmflc_states": bm.n_states,
        "iir_step_us": iir_us,
        "goal_svr_step_us": 100.0,
        "goal_speedup": 20.0,
        "pinned_core": core,
        "machine": machine_info(),
    }


def bench_control(*, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Per-cycle cost of the TAWE controller: the control model update (closure, Λ, M_ct, C_ct,
    g_ct and the hand regressor; numba, and its numpy reference as the baseline) and the IO-RAC step with 121 BMFLC components per DOF
    (3-6 Hz, sec. 6.2.3), timed separately on one core."""

    core = pin_one_core()
    prog = progress or (lambda d, t: None)
    model = TaweControlModel()
    freqs = tuple(np.linspace(3.0, 6.0, 121))
    ctl = TrackingController(
        ControllerConfig(
            kind="iorac", k_eps=(4.0, 4.0), k_chi=(0.25, 0.25), c_r1=2.0, gamma_inv=(1.0,) * 10, bmflc_freqs_hz=freqs
        ),
        n_p=model.n_p,
    )
    n = 200 if quick else 1000
    rho = np.radians(np.array([20.0, -8.0]))
    rd = np.array([0.3, -0.1])
    model.update(rho, rd)
    ctl.step(0.0, rho, rd, rho, rd, np.zeros(2), model)
    t_upd = 0.0
    t_ctl = 0.0
    for k in range(n):
        r = rho + 0.01 * np.sin(0.1 * k)
        t0 = time.perf_counter()
        model.update(r, rd)
        t1 = time.perf_counter()
        ctl.step(k / 250.0, r, rd, rho, rd, np.zeros(2), model)
        t2 = time.perf_counter()
        t_upd += t1 - t0
        t_ctl += t2 - t1
        if (k + 1) % 100 == 0:
            prog(k + 1, n)
    ref = TaweControlModel(fast=False)
    m = max(20, n // 10)
    t0 = time.perf_counter()
    for k in range(m):
        ref.update(rho + 0.01 * np.sin(0.1 * k), rd)
    t_ref = (time.perf_counter() - t0) / m
    return {
        "bench": "control",
        "what": "TAWE IO-RAC cycle: control-model update + controller step with 2 x 121 BMFLC components",
        "model_update_us": t_upd / n * 1e6,
        "model_update_reference_us": t_ref * 1e6,
        "model_update_speedup": t_ref / (t_upd / n),
        "controller_step_us": t_ctl / n * 1e6,
        "cycle_us": (t_upd + t_ctl) / n * 1e6,
        "n_adaptive_parameters": int(ctl.p_hat.size),
        "budget_us": 1000.0,
        "pinned_core": core,
        "machine": machine_info(),
    }
