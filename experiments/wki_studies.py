"""WKI reproductions (ch. 3): ``wki-classify`` (Fig. 3.6), ``wki-full`` (Fig. 3.7-3.10) and
``wki-wkmt`` (sec. 3.4 on simulated data). See docs/wki.md for the comparison with the text."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, lfilter, lfilter_zi

from experiments.plotting import plt, save
from experiments.wki_data import D_A1, D_A2, RADII, XI_A1, ReferenceModel, make_motion, synthesize
from tawe_engine import geometry as geo
from tawe_engine.dynamics.workspace import ENVELOPE_RUD_RAD, ENVELOPE_WFE_RAD, in_circumduction_envelope
from tawe_engine.estimation.wki import WKIConfig, WristKinematicsIdentifier
from tawe_engine.kinematics.wkmt import wkmt_forward, wkmt_measurement
from tawe_engine.kinematics.wrist import ellipsoid_d
from tawe_engine.signals import quasi_periodic

__all__ = ["run_classify", "run_exo", "run_full", "run_wkmt"]

Array = NDArray[np.float64]
MODELS = ("frtw", "fwtr", "wrwr")


def _quat_err(a: Array, b: Array) -> float:
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def _primary_errors(w: WristKinematicsIdentifier, c_true: float | None = None, d_a1_true: Array = D_A1) -> dict[str, float]:
    e = w.estimate()
    out = {
        "xi_a1": _quat_err(e.xi_a1, XI_A1),
        "d_a1_m": float(np.linalg.norm(e.d_a1 - d_a1_true)),
        "d_a2_m": float(np.linalg.norm(e.d_a2 - D_A2)),
    }
    if c_true is not None:
        out["c_xi"] = float(abs(e.c_xi - c_true))
    return out


# ----------------------------------------------------------------------------- wki-classify


def run_classify(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Simplified model, noise-free 250 Hz, ±55° WFE / ±25° RUD, 3·10⁴ steps (Fig. 3.6)."""
    prog = progress or (lambda d, t: None)
    n = 10000 if quick else 30000
    seed = 5
    cfg = WKIConfig(model="simplified", sparsity=False)
    c_xi: dict[str, float] = {}
    errs: dict[str, dict[str, float]] = {}
    traces: dict[str, Array] = {}
    total = 3 + 3 * (2 if quick else 5) + (0 if quick else 3 * 5)
    done = 0
    for model in MODELS:
        _, xi, d = synthesize(ReferenceModel(model, 1), np.random.default_rng(seed), n)
        w = WristKinematicsIdentifier(cfg)
        tr = np.zeros((n, 8))
        for k in range(n):
            est = w.step(xi[k], d[k])
            tr[k] = [est.c_xi, _quat_err(est.xi_a1, XI_A1), *(est.d_a1 - D_A1), *(est.d_a2 - D_A2)][:8]
        traces[model] = tr
        c_xi[model] = float(w.x[4])
        e = _primary_errors(w)
        errs[model] = {"err_xi_a1": e["xi_a1"], "err_d_a1_m": e["d_a1_m"], "err_d_a2_m": e["d_a2_m"]}
        done += 1
        prog(done, total)

    # c_ξ against motion amplitude (WFE amplitude; RUD = WFE/2.2)
    def final_c_xi(model: str, s: int, amp: tuple[float, float] = (55.0, 25.0)) -> float:
        _, xi, d = synthesize(ReferenceModel(model, 1), np.random.default_rng(s), n, amplitude_deg=amp)
        w = WristKinematicsIdentifier(cfg)
        for k in range(n):
            w.step(xi[k], d[k])
        return float(w.x[4])

    amps = [15.0, 55.0] if quick else [15.0, 25.0, 40.0, 55.0, 65.0]
    seeds = [] if quick else [0, 1, 2, 3, 4]  # robustness over random motions
    vs_amp: dict[str, list[float]] = {m: [] for m in MODELS}
    per_seed: dict[str, list[float]] = {m: [] for m in MODELS}
    for model in MODELS:
        for a in amps:
            vs_amp[model].append(final_c_xi(model, seed, (a, a / 2.2)))
            done += 1
            prog(done, total)
        for s in seeds:
            per_seed[model].append(final_c_xi(model, s))
            done += 1
            prog(done, total)
    # plots: Fig. 3.6 (a)-(d) and c_ξ against amplitude
    t = np.arange(n) / 250.0
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5))
    ax[0, 0].plot(t, traces["frtw"][:, 1])
    ax[0, 0].set_ylabel("‖ξ̂_a1 − ξ_a1‖ (FRTW)")
    ax[0, 1].plot(t, traces["frtw"][:, 2:5] * 100)
    ax[0, 1].set_ylabel("d̂_a1 − d_a1 (cm)")
    ax[1, 0].plot(t, traces["frtw"][:, 5:8] * 100)
    ax[1, 0].set_ylabel("d̂_a2 − d_a2 (cm)")
    for m in MODELS:
        ax[1, 1].plot(t, traces[m][:, 0], label=m)
    for c in (1.0, -1.0, -0.5):
        ax[1, 1].axhline(c, color="k", lw=0.5, ls=":")
    ax[1, 1].set_ylabel("ĉ_ξ")
    ax[1, 1].legend(fontsize=8)
    for a in ax.ravel():
        a.set_xlabel("t (s)")
    fig.suptitle("Simplified WKI model, regular EKF, noise-free (cf. Fig. 3.6)")
    p1 = save(fig, out_dir / "wki_classify.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for m in MODELS:
        ax.plot(amps, vs_amp[m], "o-", label=m)
    for c in (1.0, -1.0, -0.5):
        ax.axhline(c, color="k", lw=0.5, ls=":")
    ax.set_xlabel("WFE amplitude (deg); RUD = WFE/2.2")
    ax.set_ylabel(f"ĉ_ξ after {n} steps")
    ax.legend(fontsize=8)
    p2 = save(fig, out_dir / "wki_classify_amplitude.png")
    return {
        "experiment": "wki-classify",
        "quick": quick,
        "steps": n,
        "seed": seed,
        "c_xi": c_xi,
        **{f"errors_{m}": errs[m] for m in MODELS},
        "c_xi_vs_amplitude": {"wfe_amplitude_deg": amps, **vs_amp},
        "c_xi_per_seed": {"seeds": seeds, **per_seed},
        "plots": [p1, p2],
    }


# ----------------------------------------------------------------------------- wki-full


def _envelope_grid(step_deg: float) -> Array:
    W, R = np.meshgrid(np.radians(np.arange(-65, 65.01, step_deg)), np.radians(np.arange(-40, 25.01, step_deg)), indexing="ij")
    m = in_circumduction_envelope(W, R)
    return np.stack([W[m], R[m]], axis=1)


def _noise(rng: np.random.Generator, n: int, rows: int, peak: float) -> Array:
    f = [list(np.linspace(20.0, 20.0 * np.sqrt(5.0), 20))] * rows
    return np.asarray(quasi_periodic(rng, f, [peak] * rows)(np.arange(n) / 250.0).T)


def _add_noise(xi: Array, d: Array, rng: np.random.Generator) -> tuple[Array, Array]:
    """±2 mm and ±2° high-frequency quasi-periodic noise (sec. 3.3.3) on d and on the Euler angles."""
    n = xi.shape[0]
    dn = d + _noise(rng, n, 3, 0.002)
    ang = _noise(rng, n, 3, np.radians(2.0))
    xin = np.array([geo.euler_zyx_to_quat(geo.quat_to_euler_zyx(xi[k]) + ang[k]) for k in range(n)])
    return xin, dn


def _evaluate(w: WristKinematicsIdentifier, model: ReferenceModel, grid: Array) -> tuple[Array, Array]:
    xg, dg = model.kinematics(grid)
    derr = np.array([np.linalg.norm(w.predict_d_a_end(xg[i]) - dg[i]) for i in range(grid.shape[0])])
    rerr = np.array([abs(w.constraint_residual(xg[i])) for i in range(grid.shape[0])])
    return derr, rerr


def run_full(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Full model with regular EKF vs SP-EKF (and the simplified model), clean and noisy, on
    reference 1 (WRWR + d_wrist,r,2) and reference 2 (FWTR + d_wrist,r,3) (Fig. 3.7-3.10)."""
    prog = progress or (lambda d, t: None)
    n = 10000 if quick else 30000
    release = min(15000, n // 2)
    grid = _envelope_grid(10.0 if quick else 5.0)
    refs = {"ref1": (ReferenceModel("wrwr", 2), -0.5), "ref2": (ReferenceModel("fwtr", 3), -1.0)}
    # d_wrist,r,3 has a rest value (the ellipsoid's [0, c2, 0] and nothing from D_lin) that no
    # data can separate from d_a1: compare with the equivalent d_a1 + Ω_a1 d_wrist(0).
    Ra1 = geo.quat_to_matrix(XI_A1)
    d_a1_equiv = {"ref1": D_A1, "ref2": D_A1 + Ra1 @ ellipsoid_d(np.eye(3), RADII)}
    variants = {
        "spekf": WKIConfig(model="full", sparsity=True, secondary_release_steps=release),
        "ekf": WKIConfig(model="full", sparsity=False, secondary_release_steps=release),
        "simplified": WKIConfig(model="simplified", sparsity=False),
    }
    cases: dict[str, Any] = {}
    maps: dict[str, tuple[Array, Array]] = {}
    sparse_vals: dict[str, Array] = {}
    total = len(refs) * 2 * len(variants)
    done = 0
    for rname, (model, c_true) in refs.items():
        rng = np.random.default_rng(2)
        _, xi, d = synthesize(model, rng, n, amplitude_deg=(72.0, 36.0), offset_deg=(0.0, -7.5))
        noisy = _add_noise(xi, d, np.random.default_rng(3))
        for noise_name, (xs, ds) in (("clean", (xi, d)), ("noisy", noisy)):
            for vname, cfg in variants.items():
                w = WristKinematicsIdentifier(cfg)
                for k in range(n):
                    w.step(xs[k], ds[k])
                derr, rerr = _evaluate(w, model, grid)
                key = f"{rname}_{noise_name}_{vname}"
                cases[key] = {
                    "max_d_err_mm_in_envelope": float(derr.max() * 1e3),
                    "mean_d_err_mm_in_envelope": float(derr.mean() * 1e3),
                    "fraction_envelope_r_below_0_01": float(np.mean(rerr < 0.01)),
                    "primary_param_err": _primary_errors(w, c_true, d_a1_equiv[rname]),
                    "sparse_fraction_zero": w.sparse_fraction_zero(),
                    "c_xi": float(w.x[4]),
                    "rejected_steps": w.rejected,
                }
                if noise_name == "clean" and vname == "spekf":
                    maps[rname] = (derr, rerr)
                if rname == "ref2" and noise_name == "clean" and vname != "simplified":
                    sparse_vals[vname] = np.abs(w.x[w.layout.sparse_indices()]) * np.where(
                        w.layout.length_mask()[w.layout.sparse_indices()], 100.0, 1.0
                    )
                done += 1
                prog(done, total)
    # Fig. 3.7-style maps
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    th = np.linspace(0, 2 * np.pi, 300)
    rs = np.where(np.sin(th) >= 0, ENVELOPE_RUD_RAD[1], -ENVELOPE_RUD_RAD[0])
    for j, rname in enumerate(maps):
        derr, rerr = maps[rname]
        for i, (vals, lab) in enumerate(((derr * 1e3, "‖d_est − d‖ (mm)"), (rerr, "|r_λ,wrist,est|"))):
            sc = ax[i, j].scatter(np.degrees(grid[:, 1]), np.degrees(grid[:, 0]), c=vals, s=40, cmap="viridis")
            ax[i, j].plot(np.degrees(rs * np.sin(th)), np.degrees(ENVELOPE_WFE_RAD * np.cos(th)), "r:")
            fig.colorbar(sc, ax=ax[i, j], label=lab)
            ax[i, j].set_title(f"{rname}, SP-EKF, clean", fontsize=9)
            ax[i, j].set_xlabel("RUD (deg)")
            ax[i, j].set_ylabel("WFE (deg)")
    p1 = save(fig, out_dir / "wki_full_maps.png")
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for vname, vals in sparse_vals.items():
        ax.semilogy(np.maximum(vals, 1e-12), ".", label=vname)
    ax.set_xlabel("sparse parameter index (c_FLC, D_lin, D_FLC)")
    ax.set_ylabel("|value| (lengths in cm)")
    ax.legend()
    ax.set_title("Sparsity of the identified model, reference 2, clean (cf. Fig. 3.9)")
    p2 = save(fig, out_dir / "wki_full_sparsity.png")
    return {
        "experiment": "wki-full",
        "quick": quick,
        "steps": n,
        "secondary_release_steps": release,
        "grid_step_deg": 10.0 if quick else 5.0,
        "cases": cases,
        "plots": [p1, p2],
    }


# ----------------------------------------------------------------------------- wki-wkmt


def _wkmt_ik(R: Array, p: Array, guess: Array) -> Array:
    """WKMT joint angles ρ (6,) with forward kinematics (R, p), Newton from ``guess``."""
    rho = guess.copy()
    for _ in range(200):
        Rc, pc = wkmt_forward(rho)
        E = Rc.T @ R
        err = np.concatenate([pc - p, 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])])
        if np.max(np.abs(err)) < 1e-12:
            break
        J = np.zeros((6, 6))
        for i in range(6):
            e = np.zeros(6)
            e[i] = 1e-7
            Rp, pp = wkmt_forward(rho + e)
            Ep = Rp.T @ R
            ep = np.concatenate([pp - p, 0.5 * np.array([Ep[2, 1] - Ep[1, 2], Ep[0, 2] - Ep[2, 0], Ep[1, 0] - Ep[0, 1]])])
            J[:, i] = (ep - err) / 1e-7
        step = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), err)  # damped least squares
        big = np.max(np.abs(step))
        if big > 0.2:
            step *= 0.2 / big
        rho = np.angle(np.exp(1j * (rho - step)))  # wrap to (−π, π]
    Rc, pc = wkmt_forward(rho)
    if np.max(np.abs(pc - p)) > 1e-6 or np.max(np.abs(Rc - R)) > 1e-6:
        raise RuntimeError("WKMT inverse kinematics did not converge (pose out of reach?)")
    return rho


def run_wkmt(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """WKI fed through the WKMT measurement path (Table 3.1, eq. 3.29-3.31) at 200 Hz with a
    10 Hz low-pass, while the forearm attachment slides: d_a1 moves 1 cm over 60 s."""
    prog = progress or (lambda d, t: None)
    fs = 200.0
    warm = 30.0
    slide = 60.0
    T = 40.0 if quick else warm + slide + 10.0
    n = int(T * fs)
    rng = np.random.default_rng(7)
    rho = make_motion(rng, n, fs, amplitude_deg=(50.0, 22.0))
    t = np.arange(n) / fs
    drift = np.clip((t - warm) / slide, 0.0, 1.0)[:, None] * np.array([0.0, 0.01, 0.0])  # 1 cm distal
    enc_noise = 2 * np.pi / 4096
    b, a = butter(2, 10.0 / (fs / 2))
    xi_true = np.zeros((n, 4))
    d_true = np.zeros((n, 3))
    enc = np.zeros((n, 4))
    guess = np.array([0.0, 0.0, -0.7, 1.4, -0.7, 0.0])  # elbow-bent start, away from the z-z singularity
    for k in range(n):
        m = ReferenceModel("frtw", 1, d_a1=tuple(D_A1 + drift[k]))
        xk, dk = m.kinematics(rho[k : k + 1])
        xi_true[k], d_true[k] = xk[0], dk[0]
        # the WKMT's A1 and A2 frames are the forearm and hand frames (sec. 3.2.3)
        guess = _wkmt_ik(geo.quat_to_matrix(xi_true[k]), d_true[k], guess)
        enc[k] = guess[:4]
        if (k + 1) % 400 == 0:
            prog((k + 1) / n * 0.5, 1.0)
    noise = np.random.default_rng(8)
    enc_meas = np.round((enc + noise.normal(0, enc_noise, enc.shape)) / enc_noise) * enc_noise
    quat_meas = np.array([geo.quat_normalize(q + noise.normal(0, 2e-3, 4)) for q in xi_true])
    zi = lfilter_zi(b, a)
    enc_f = lfilter(b, a, enc_meas, axis=0, zi=zi[:, None] * enc_meas[0])[0]
    quat_f = lfilter(b, a, quat_meas, axis=0, zi=zi[:, None] * quat_meas[0])[0]
    cfg = WKIConfig(model="simplified", sparsity=False, rate_hz=fs)
    w = WristKinematicsIdentifier(cfg)
    est = np.zeros((n, 3))
    for k in range(n):
        xi_k, d_k = wkmt_measurement(enc_f[k], quat_f[k])
        e = w.step(xi_k, d_k)
        est[k] = e.d_a1
        if (k + 1) % 400 == 0:
            prog(0.5 + (k + 1) / n * 0.5, 1.0)
    true_da1 = D_A1 + drift
    err = np.linalg.norm(est - true_da1, axis=1) * 1e3
    after = t >= warm
    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax[0].plot(t, true_da1[:, 1] * 100, "k", label="true d_a1,y")
    ax[0].plot(t, est[:, 1] * 100, "--", label="WKI estimate")
    ax[0].set_ylabel("d_a1,y (cm)")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, err)
    ax[1].set_ylabel("‖d̂_a1 − d_a1‖ (mm)")
    ax[1].set_xlabel("t (s)")
    fig.suptitle("WKI through the WKMT path (200 Hz, 10 Hz low-pass) with a sliding attachment")
    p1 = save(fig, out_dir / "wki_wkmt.png")
    return {
        "experiment": "wki-wkmt",
        "quick": quick,
        "rate_hz": fs,
        "lowpass_hz": 10.0,
        "duration_s": T,
        "warmup_s": warm,
        "slide_m": 0.01 if not quick else float(drift[-1, 1]),
        "d_a1_true_drift_m": float(true_da1[-1, 1] - true_da1[0, 1]),
        "d_a1_est_drift_m": float(est[-1, 1] - est[int(warm * fs), 1]),
        "tracking_rms_err_mm_after_warmup": float(np.sqrt(np.mean(err[after] ** 2))) if after.any() else None,
        "max_err_mm_after_warmup": float(err[after].max()) if after.any() else None,
        "final_err_mm": float(err[-1]),
        "plots": [p1],
    }


# ----------------------------------------------------------------------------- wki-exo


def run_exo(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """WKI fed by the simulated TAWE: the user PID moves the wrist of the constrained plant, the
    six exoskeleton joint angles (12-bit encoders) give ξ_a,end and d_a,end by forward kinematics,
    and the simplified WKI identifies the subject and estimates the wrist angles ρ (the control
    output y) — for the FRTW and ellipsoidal plants."""
    from tawe_engine.dynamics.plant import Excitation, TawePlant
    from tawe_engine.kinematics.tawe_chain import ExoForwardKinematics
    from tawe_engine.kinematics.wrist import WristModel
    from tawe_engine.params import TaweParams

    prog = progress or (lambda d, t: None)
    n = 7500 if quick else 30000
    lsb = 2 * np.pi / 4096
    p = TaweParams()
    xi_true = geo.euler_zyx_to_quat(p.rf1Dev)
    ref = quasi_periodic(np.random.default_rng(3), [list(np.linspace(0.13, 0.5, 6))] * 2, [1.0, 0.5])
    exc = Excitation(ref_freq_hz=ref.freq_hz, ref_a=ref.a, ref_b=ref.b)
    out: dict[str, Any] = {}
    traces = {}
    for j, kind in enumerate(("frtw", "ellipsoidal")):
        plant = TawePlant(p, WristModel(kind), excitation=exc)
        r0, rd0, _ = exc.reference(0.0)
        plant.reset(r0, rd0)
        fk = ExoForwardKinematics(plant.tree)
        w = WristKinematicsIdentifier(WKIConfig(model="simplified", sparsity=False))
        rho_err = np.zeros((n, 2))
        for k in range(n):
            plant.step(4)
            enc = np.round(plant.q[2:] / lsb) * lsb
            est = w.step(*fk.measure(enc))
            rho_err[k] = est.rho - plant.q[:2]
            if (k + 1) % 2500 == 0:
                prog(j + (k + 1) / n, 2)
        late = rho_err[n // 2 :]
        out[kind] = {
            "err_d_a1_m": float(np.linalg.norm(est.d_a1 - np.asarray(p.l11))),
            "err_d_a2_m": float(np.linalg.norm(est.d_a2 - np.asarray(p.l12))),
            "err_xi_a1": _quat_err(est.xi_a1, xi_true),
            "c_xi": est.c_xi,
            "rho_rms_err_deg_second_half": [float(v) for v in np.degrees(np.sqrt(np.mean(late**2, axis=0)))],
        }
        traces[kind] = rho_err
    t = np.arange(n) / 250.0
    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for kind, e in traces.items():
        ax[0].plot(t, np.degrees(e[:, 0]), label=kind)
        ax[1].plot(t, np.degrees(e[:, 1]), label=kind)
    ax[0].set_ylabel("ρ̂_WFE − ρ_WFE (deg)")
    ax[1].set_ylabel("ρ̂_RUD − ρ_RUD (deg)")
    ax[1].set_xlabel("t (s)")
    ax[0].legend(fontsize=8)
    fig.suptitle("WKI from the exoskeleton's encoders on the simulated TAWE (simplified model)")
    path = save(fig, out_dir / "wki_exo.png")
    return {"experiment": "wki-exo", "quick": quick, "steps": n, "encoder_bits": 12, "models": out, "plots": [path]}
