"""WKI reproductions (ch. 3): ``wki-classify`` (Fig. 3.6), ``wki-full`` (Fig. 3.7-3.10) and
``wki-wkmt`` (sec. 3.4 on simulated data). See docs/wki.md for the comparison with the text."""

from __future__ import annotations

import os
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.plotting import plt, save
from experiments.wki_data import D_A1, D_A2, RADII, XI_A1, ReferenceModel, make_motion, synthesize
from tawe_engine import geometry as geo
from tawe_engine.dynamics.plant import Excitation, TawePlant
from tawe_engine.dynamics.workspace import ENVELOPE_RUD_RAD, ENVELOPE_WFE_RAD, in_circumduction_envelope
from tawe_engine.errors import SimulationError
from tawe_engine.estimation.wki import WKIConfig, WristKinematicsIdentifier
from tawe_engine.kinematics.tawe_chain import ExoForwardKinematics
from tawe_engine.kinematics.wkmt import wkmt_forward, wkmt_jacobian, wkmt_measurement_two_imus
from tawe_engine.kinematics.wrist import WristModel, ellipsoid_d
from tawe_engine.params import TaweParams
from tawe_engine.signals import quasi_periodic
from tawe_lab.study import dask_client, submit_tasks, task_result

__all__ = ["run_classify", "run_exo", "run_full", "run_wkmt"]

Array = NDArray[np.float64]
MODELS = ("frtw", "fwtr", "wrwr")


def _quat_err(a: Array, b: Array) -> float:
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def _primary_errors(
    w: WristKinematicsIdentifier, c_true: float | None = None, d_a1_true: Array = D_A1, d_a2_true: Array = D_A2
) -> dict[str, float]:
    e = w.estimate()
    out = {
        "xi_a1": _quat_err(e.xi_a1, XI_A1),
        "d_a1_m": float(np.linalg.norm(e.d_a1 - d_a1_true)),
        "d_a2_m": float(np.linalg.norm(e.d_a2 - d_a2_true)),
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
    def final_c_xi(model: str, s: int, amp: tuple[float, float] = (55.0, 25.0)) -> tuple[float, float]:
        """(ĉ_ξ after n steps, the least-squares c_ξ of the same motion)."""
        _, xi, d = synthesize(ReferenceModel(model, 1), np.random.default_rng(s), n, amplitude_deg=amp)
        w = WristKinematicsIdentifier(cfg)
        for k in range(n):
            w.step(xi[k], d[k])
        return float(w.x[4]), float(_equivalent(xi, d)["c_xi"])

    amps = [15.0, 55.0] if quick else [15.0, 25.0, 40.0, 55.0, 65.0]
    seeds = [] if quick else [0, 1, 2, 3, 4]  # robustness over random motions
    vs_amp: dict[str, list[float]] = {m: [] for m in MODELS}
    eq_amp: dict[str, list[float]] = {m: [] for m in MODELS}
    per_seed: dict[str, list[float]] = {m: [] for m in MODELS}
    for model in MODELS:
        for a in amps:
            c_hat, c_eq = final_c_xi(model, seed, (a, a / 2.2))
            vs_amp[model].append(c_hat)
            eq_amp[model].append(c_eq)
            done += 1
            prog(done, total)
        for s in seeds:
            per_seed[model].append(final_c_xi(model, s)[0])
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
    for j, m in enumerate(MODELS):
        ax.plot(amps, vs_amp[m], "o-", color=f"C{j}", label=f"{m}: EKF")
        ax.plot(amps, eq_amp[m], "--", color=f"C{j}", label=f"{m}: least squares")
    for c in (1.0, -1.0, -0.5):
        ax.axhline(c, color="k", lw=0.5, ls=":")
    ax.set_xlabel("WFE amplitude (deg); RUD = WFE/2.2")
    ax.set_ylabel(f"ĉ_ξ after {n} steps")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    p2 = save(fig, out_dir / "wki_classify_amplitude.png")
    return {
        "experiment": "wki-classify",
        "quick": quick,
        "steps": n,
        "seed": seed,
        "c_xi": c_xi,
        **{f"errors_{m}": errs[m] for m in MODELS},
        "c_xi_vs_amplitude": {"wfe_amplitude_deg": amps, **vs_amp},
        "c_xi_least_squares_vs_amplitude": {"wfe_amplitude_deg": amps, **eq_amp},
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


def _d_errors(w: WristKinematicsIdentifier, xg: Array, dg: Array) -> Array:
    """‖d_est − d‖ (m) at each grid pose: xg (G, 4), dg (G, 3) -> (G,)."""
    return np.array([np.linalg.norm(w.predict_d_a_end(xg[i]) - dg[i]) for i in range(xg.shape[0])])


def _evaluate(w: WristKinematicsIdentifier, xg: Array, dg: Array) -> tuple[Array, Array]:
    """‖d_est − d‖ (m) and |r_λ,wrist,est| on the grid poses."""
    return _d_errors(w, xg, dg), np.array([abs(w.constraint_residual(q)) for q in xg])


# The covariances of eq. 3.37-3.39 read with lengths in centimetres (every length variance × 1e-4,
# a_sp of lengths × 100): the reading we used first, kept for the comparison in docs/wki.md.
CM_READING: dict[str, float] = {
    "p0_length_m2": 1e-10, "q_length_m2": 1e-14, "r_translation_m2": 1e-10, "r_h_translation_m2": 1e-10, "a_sp_length": 1000.0,
}  # fmt: skip
MOTION_SEEDS = (2, 0, 1, 4, 7)  # the first is the main study's motion
R_SP_SWEEP = (1.0, 10.0, 3.0, 100.0)  # R_WKI,sp: the text's first, then weaker sparsity
Q_LENGTH_SWEEP = (1e-10, 1e-12, 1e-11)  # Q_WKI,p on lengths (m²): the text's first, then a longer memory
MOTION_KEYS = (
    "max_d_err_mm", "fraction_r_below_0_01", "xi_a1_err", "d_a1_err_mm", "d_a2_err_mm", "c_xi",
    "c_xi_err_equivalent", "d_a1_err_equivalent_mm", "d_a2_err_equivalent_mm",
)  # fmt: skip


def _full_data(model: ReferenceModel, n: int, seed: int) -> tuple[Array, Array]:
    """The full-model studies' motion: WFE ±72°, RUD −43.5…+28.5°, so the data cover the envelope."""
    _, xi, d = synthesize(model, np.random.default_rng(seed), n, amplitude_deg=(72.0, 36.0), offset_deg=(0.0, -7.5))
    return xi, d


def _equivalent(xi: Array, d: Array) -> dict[str, Any]:
    """The primary parameters a model without FLC and linear terms fits best to clean data, at the
    true ξ_a,1 (least squares over the record): c_ξ of eq. 3.16 (the nominal 1 / −1 / −0.5 hold
    only for small angles, sec. 3.1.3) and d_a,1, d_a,2 of eq. 3.15 with d_wrist = 0 (what the
    data can tell of the attachments when the wrist itself translates: ref. 1 splits D_a,1,2)."""
    sub = slice(None, None, 10)
    w0, w1 = (
        WristKinematicsIdentifier(WKIConfig(model="simplified", sparsity=False, xi_a1_0=tuple(XI_A1), c_xi_0=c))
        for c in (0.0, 1.0)
    )  # type: ignore[arg-type]
    r0 = np.array([w0.constraint_residual(q) for q in xi[sub]])
    s = np.array([w1.constraint_residual(q) for q in xi[sub]]) - r0  # the c_ξ term's regressor
    # d_a,end = d_a,1 + Ω_a,1 Ω_wrist d_a,2 = d_a,1 + Ω(ξ_a,end) d_a,2 (eq. 3.10b)
    R = np.array([geo.quat_to_matrix(q) for q in xi[sub]])
    A = np.concatenate([np.broadcast_to(np.eye(3), R.shape), R], axis=2).reshape(-1, 6)
    sol = np.linalg.lstsq(A, d[sub].reshape(-1), rcond=None)[0]
    return {"c_xi": float(-(r0 @ s) / (s @ s)), "d_a1_m": sol[:3].tolist(), "d_a2_m": sol[3:].tolist()}


def l1_least_squares(A: Array, y: Array, lam: Array, *, max_iter: int = 50000, tol: float = 1e-13) -> Array:
    """argmin_θ ‖A θ − y‖² + Σ_j lam_j |θ_j| by accelerated proximal gradient (FISTA).

    A (N, p), y (N,), lam (p,) ≥ 0 (0: not penalized). Stops when no component moves by more
    than ``tol`` in one iteration. Without any penalty: the minimum-norm least-squares solution."""
    if not np.any(lam):
        return np.asarray(np.linalg.lstsq(A, y, rcond=None)[0])
    G = A.T @ A
    g = A.T @ y
    step = 1.0 / (2.0 * float(np.linalg.eigvalsh(G)[-1]))
    thr = step * np.asarray(lam, dtype=float)
    x = np.zeros(G.shape[0])
    z, t = x.copy(), 1.0
    for _ in range(max_iter):
        v = z - step * 2.0 * (G @ z - g)
        xn = np.sign(v) * np.maximum(np.abs(v) - thr, 0.0)
        tn = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        z = xn + (t - 1.0) / tn * (xn - x)
        done = float(np.max(np.abs(xn - x))) < tol
        x, t = xn, tn
        if done:
            break
    return x


def _design(w: WristKinematicsIdentifier, xi: Array, d: Array, rows: slice, cols: NDArray[np.intp]) -> tuple[Array, Array]:
    """Rows ``rows`` of the pseudo-observation at w's state (N, r) and their exact Jacobian with
    respect to the states ``cols`` (N, r, p), for measured ξ_a,end (N, 4) and d_a,end (N, 3)."""
    lin = [w.linearize(xi[k], d[k]) for k in range(xi.shape[0])]
    return np.array([h[rows] for h, _ in lin]), np.array([H[rows][:, cols] for _, H in lin])


def _batch_fit(cfg: WKIConfig, model: ReferenceModel, xi: Array, d: Array, grid: Array, equiv: dict[str, Any]) -> dict[str, Any]:
    """The filter's cost minimized over the whole record at once (every 10th step), at the true
    ξ_a,1: what the recursion would reach if it remembered everything it saw. At a fixed ξ_a,1
    eq. 3.16 is linear in [c_ξ, c_FLC] and eq. 3.15 in [d_a,1, d_a,2, vec D_lin, vec D_FLC], and
    the cost Σ_k (r_k²/R_r + ‖e_k‖²/R_d) + N·f_sp²/R_sp separates into the two, since
    f_sp² ≈ Σ a_sp|x_sp| (eq. 3.27 where |a_sp x| ≫ c_sp): R_r = R_WKI,h of the constraint,
    R_d = R_WKI,d + R_WKI,h. With ``cfg.sparsity`` False: plain (minimum-norm) least squares."""
    w = WristKinematicsIdentifier(cfg)
    w.x[0:4] = model.xi_a1
    L = w.layout
    xg, dg = model.kinematics(grid)
    sub = slice(None, None, 10)
    parts = (  # rows, columns, first penalized column, a_sp, R
        (slice(0, 1), np.arange(L.i_cxi, L.i_cflc + L.m), 1, cfg.a_sp, cfg.r_h_constraint),
        (slice(1, 4), np.arange(L.i_da1, L.n_params), L.i_dlin - L.i_da1, cfg.a_sp_length, cfg.r_translation_m2 + cfg.r_h_translation_m2),
    )  # fmt: skip
    fits, zero = [], []
    for rows, cols, first_sparse, a_sp, r in parts:
        h, A = _design(w, xi[sub], d[sub], rows, cols)
        sparse = np.arange(cols.size) >= first_sparse
        lam = np.where(sparse, h.shape[0] * r * a_sp / cfg.r_sp, 0.0) if cfg.sparsity else np.zeros(cols.size)
        theta = l1_least_squares(A.reshape(-1, cols.size), -h.reshape(-1), lam)
        hg, Ag = _design(w, xg, dg, rows, cols)
        fits.append((theta, np.linalg.norm(hg + Ag @ theta, axis=1)))
        zero.extend((np.abs(a_sp * theta[sparse]) < cfg.sparse_zero_tol).tolist())
    (rot, rerr), (tr, derr) = fits
    k_lin = L.i_dlin - L.i_da1
    return {
        "max_d_err_mm_in_envelope": float(derr.max() * 1e3),
        "mean_d_err_mm_in_envelope": float(derr.mean() * 1e3),
        "fraction_envelope_r_below_0_01": float(np.mean(rerr < 0.01)),
        "sparse_fraction_zero": float(np.mean(zero)),
        "c_xi": float(rot[0]),
        "d_linear_m_per_rad": tr[k_lin : k_lin + 6].reshape(2, 3).T.tolist(),
        "d_a1_err_equivalent_mm": float(np.linalg.norm(tr[0:3] - np.asarray(equiv["d_a1_m"])) * 1e3),
        "d_a2_err_equivalent_mm": float(np.linalg.norm(tr[3:6] - np.asarray(equiv["d_a2_m"])) * 1e3),
    }


def _full_case(
    cfg: WKIConfig,
    model: ReferenceModel,
    xi: Array,
    d: Array,
    grid: Array,
    c_true: float,
    d_a1_true: Array,
    equiv: dict[str, Any],
) -> tuple[dict[str, Any], WristKinematicsIdentifier, Array, Array]:
    """Run one identification over the whole record and score it on the envelope grid; primary
    parameters against the nominal truth and against the data's equivalent (:func:`_equivalent`).
    The max error on the grid is also taken at 11 snapshots over the second half of the record
    (how much the model still moves once it has converged)."""
    w = WristKinematicsIdentifier(cfg)
    n = xi.shape[0]
    snap_steps = set(np.linspace(n // 2, n, 11).astype(int).tolist())
    xg, dg = model.kinematics(grid)
    snaps: list[float] = []
    for k in range(n):
        w.step(xi[k], d[k])
        if k + 1 in snap_steps:
            snaps.append(float(_d_errors(w, xg, dg).max() * 1e3))
    derr, rerr = _evaluate(w, xg, dg)
    case = {
        "max_d_err_mm_in_envelope": float(derr.max() * 1e3),
        "mean_d_err_mm_in_envelope": float(derr.mean() * 1e3),
        "fraction_envelope_r_below_0_01": float(np.mean(rerr < 0.01)),
        "primary_param_err": _primary_errors(w, c_true, d_a1_true),
        "primary_param_err_equivalent": _primary_errors(
            w, equiv["c_xi"], np.asarray(equiv["d_a1_m"]), np.asarray(equiv["d_a2_m"])
        ),
        "sparse_fraction_zero": w.sparse_fraction_zero(),
        "c_xi": float(w.x[4]),
        "rejected_steps": w.rejected,
        "snapshot_steps": sorted(snap_steps),
        "snapshot_max_d_err_mm": snaps,
    }
    return case, w, derr, rerr


def _plot_sweep(ax: Any, x: tuple[float, ...], lines: tuple[tuple[Any, str, str], ...], color: str) -> None:
    """Each (values over ``x``, marker, label) of ``lines`` against the swept ``x`` on a log axis,
    in increasing x (the sweeps list the text's value first)."""
    o = np.argsort(x)
    for y, mk, label in lines:
        ax.semilogx(np.asarray(x)[o], np.asarray(y)[o], mk, color=color, label=label)


def _full_refs() -> dict[str, tuple[ReferenceModel, float]]:
    return {"ref1": (ReferenceModel("wrwr", 2), -0.5), "ref2": (ReferenceModel("fwtr", 3), -1.0)}


def _d_a1_equiv(rname: str) -> Array:
    # d_wrist,r,3 has a rest value (the ellipsoid's [0, c2, 0] and nothing from D_lin) that no
    # data can separate from d_a1: compare with the equivalent d_a1 + Ω_a1 d_wrist(0).
    if rname == "ref1":
        return D_A1
    return np.asarray(D_A1 + geo.quat_to_matrix(XI_A1) @ ellipsoid_d(np.eye(3), RADII))


MOTION_VARIANTS = ("spekf", "ekf", "spekf_r_sp_3")


def _motion_config(vname: str) -> WKIConfig:
    return {
        "spekf": WKIConfig(model="full", sparsity=True),
        "ekf": WKIConfig(model="full", sparsity=False),
        "spekf_r_sp_3": WKIConfig(r_sp=3.0),
    }[vname]


def motion_cases(rname: str, seed: int, n: int, grid_step_deg: float) -> dict[str, dict[str, Any]]:
    """A Dask task of wki-full: one further random motion of reference ``rname``, identified by
    the SP-EKF, the EKF and the SP-EKF with R_sp = 3 (the cases of :func:`_full_case`)."""
    model, c_true = _full_refs()[rname]
    xs, ds = _full_data(model, n, seed)
    eq = _equivalent(xs, ds)
    grid = _envelope_grid(grid_step_deg)
    return {v: _full_case(_motion_config(v), model, xs, ds, grid, c_true, _d_a1_equiv(rname), eq)[0] for v in MOTION_VARIANTS}


def run_full(
    out_dir: Path, *, quick: bool = False, progress: Any = None, scheduler: str | None = None, workers: int | None = None
) -> dict[str, Any]:
    """Full model with regular EKF vs SP-EKF (and the simplified model), clean and noisy, on
    reference 1 (WRWR + d_wrist,r,2) and reference 2 (FWTR + d_wrist,r,3) (Fig. 3.7-3.10), from
    the text's start (zeros, identity ξ_a,1, every parameter free). Then the clean cases over
    further random motions, and the same SP-EKF with the centimetre reading of the covariances."""
    prog = progress or (lambda d, t: None)
    n = 10000 if quick else 30000
    grid_step = 10.0 if quick else 5.0
    grid = _envelope_grid(grid_step)
    seeds = MOTION_SEEDS[:2] if quick else MOTION_SEEDS
    refs = _full_refs()
    d_a1_equiv = {r: _d_a1_equiv(r) for r in refs}
    variants = {
        "spekf": WKIConfig(model="full", sparsity=True),
        "ekf": WKIConfig(model="full", sparsity=False),
        "simplified": WKIConfig(model="simplified", sparsity=False),
    }
    cm_variants = {
        "text_setup": WKIConfig(**CM_READING),  # type: ignore[arg-type]
        "staged_15000": WKIConfig(**CM_READING, secondary_release_steps=min(15000, n // 2)),  # type: ignore[arg-type]
    }
    cases: dict[str, Any] = {}
    maps: dict[str, tuple[Array, Array]] = {}
    sparse_vals: dict[str, Array] = {}
    per_motion: dict[str, dict[str, list[float]]] = {}
    cm: dict[str, Any] = {}
    r_sps = R_SP_SWEEP[:2] if quick else R_SP_SWEEP
    by_r_sp: dict[str, dict[str, list[float]]] = {}
    q_lens = Q_LENGTH_SWEEP[:2] if quick else Q_LENGTH_SWEEP
    by_q: dict[str, dict[str, list[float]]] = {}
    batch: dict[str, Any] = {}
    # per reference: the main cases, the R_sp and Q sweeps past the text's values, three variants
    # on every further motion and R_sp = 3 on the main one unless the sweep ran it, the cm reading,
    # the two batch fits
    r_sp_motions = 3.0
    n_sweeps = len(r_sps) - 1 + len(q_lens) - 1 + (r_sp_motions not in r_sps)
    total = len(refs) * (2 * len(variants) + n_sweeps + 3 * (len(seeds) - 1) + len(cm_variants) + 2)
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        prog(done, total)

    def record(store: dict[str, dict[str, list[float]]], key: str, case: dict[str, Any]) -> None:
        pm = store.setdefault(key, {k: [] for k in MOTION_KEYS})
        pe, pq = case["primary_param_err"], case["primary_param_err_equivalent"]
        for k, v in (
            ("max_d_err_mm", case["max_d_err_mm_in_envelope"]), ("fraction_r_below_0_01", case["fraction_envelope_r_below_0_01"]),
            ("xi_a1_err", pe["xi_a1"]), ("d_a1_err_mm", pe["d_a1_m"] * 1e3), ("d_a2_err_mm", pe["d_a2_m"] * 1e3), ("c_xi", case["c_xi"]),
            ("c_xi_err_equivalent", pq["c_xi"]), ("d_a1_err_equivalent_mm", pq["d_a1_m"] * 1e3), ("d_a2_err_equivalent_mm", pq["d_a2_m"] * 1e3),
        ):  # fmt: skip
            pm[k].append(float(v))

    # the further motions are independent of the rest: Dask tasks from the start, collected in
    # order below; the main cases run here meanwhile (one worker per core but this one's by default)
    with ExitStack() as stack:
        client = stack.enter_context(dask_client(scheduler, workers or max(1, len(os.sched_getaffinity(0)) - 1)))
        futures = submit_tasks(
            client, motion_cases, ((f"wki-full-{r}-{sd}", (r, sd, n, grid_step)) for r in refs for sd in seeds[1:])
        )
        motion_futures = {key: fut for fut, key in futures.items()}
        equivalent: dict[str, Any] = {}
        for rname, (model, c_true) in refs.items():
            xi, d = _full_data(model, n, seeds[0])
            eq = equivalent[rname] = _equivalent(xi, d)
            noisy = _add_noise(xi, d, np.random.default_rng(3))
            for noise_name, (xs, ds) in (("clean", (xi, d)), ("noisy", noisy)):
                for vname, cfg in variants.items():
                    case, w, derr, rerr = _full_case(cfg, model, xs, ds, grid, c_true, d_a1_equiv[rname], eq)
                    cases[f"{rname}_{noise_name}_{vname}"] = case
                    if noise_name == "clean" and vname != "simplified":
                        record(per_motion, f"{rname}_{vname}", case)
                    if noise_name == "clean" and vname == "spekf":
                        record(by_r_sp, rname, case)  # R_sp = 1, the text's
                        record(by_q, rname, case)  # and Q = 1e-10 m², the text's
                        maps[rname] = (derr, rerr)
                    if rname == "ref2" and noise_name == "clean" and vname != "simplified":
                        sparse_vals[vname] = np.abs(w.x[w.layout.sparse_indices()]) * np.where(
                            w.layout.length_mask()[w.layout.sparse_indices()], 100.0, 1.0
                        )
                    tick()
            swept: dict[float, dict[str, Any]] = {}
            for r_sp in r_sps[1:]:
                swept[r_sp] = _full_case(WKIConfig(r_sp=r_sp), model, xi, d, grid, c_true, d_a1_equiv[rname], eq)[0]
                record(by_r_sp, rname, swept[r_sp])
                tick()
            by_q[rname]["snapshot_max_d_err_mm"] = [cases[f"{rname}_clean_spekf"]["snapshot_max_d_err_mm"]]
            for q_len in q_lens[1:]:
                case = _full_case(WKIConfig(q_length_m2=q_len), model, xi, d, grid, c_true, d_a1_equiv[rname], eq)[0]
                record(by_q, rname, case)
                by_q[rname]["snapshot_max_d_err_mm"].append(case["snapshot_max_d_err_mm"])
                tick()
            for bname, sparsity in (("l1", True), ("least_squares", False)):
                batch[f"{rname}_{bname}"] = _batch_fit(WKIConfig(sparsity=sparsity), model, xi, d, grid, eq)
                tick()
            # the main motion: its SP-EKF and EKF ran above, and R_sp = 3 in the sweep when it had it
            if r_sp_motions not in swept:
                swept[r_sp_motions] = _full_case(WKIConfig(r_sp=r_sp_motions), model, xi, d, grid, c_true, d_a1_equiv[rname], eq)[
                    0
                ]
                tick()
            record(per_motion, f"{rname}_spekf_r_sp_3", swept[r_sp_motions])
            for seed in seeds[1:]:  # the further motions, run on the cluster meanwhile
                got, err = task_result(motion_futures[f"wki-full-{rname}-{seed}"])
                if err is not None:
                    raise SimulationError(f"wki-full motion {rname}/seed {seed}: {err}")
                for vname in MOTION_VARIANTS:
                    record(per_motion, f"{rname}_{vname}", got[vname])
                    tick()
            for vname, cfg in cm_variants.items():
                cm[f"{rname}_clean_spekf_{vname}"] = _full_case(cfg, model, xi, d, grid, c_true, d_a1_equiv[rname], eq)[0]
                tick()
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
    # per motion: accuracy and primary parameters, SP-EKF against the regular EKF (cf. Fig. 3.8)
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for j, rname in enumerate(refs):
        for vname, mk in (("spekf", "o"), ("ekf", "x"), ("spekf_r_sp_3", "^")):
            pm = per_motion[f"{rname}_{vname}"]
            ax[0].plot(pm["max_d_err_mm"], pm["fraction_r_below_0_01"], mk, color=f"C{j}", label=f"{rname} {vname}")
            ax[1].plot(pm["d_a1_err_mm"], pm["d_a2_err_mm"], mk, color=f"C{j}", label=f"{rname} {vname}")
            ax[2].plot(range(len(seeds)), pm["xi_a1_err"], mk + "-", color=f"C{j}", label=f"{rname} {vname}")
    ax[0].axvline(1.5, color="C0", lw=0.6, ls=":")
    ax[0].axvline(3.0, color="C1", lw=0.6, ls=":")
    ax[0].axhline(0.95, color="k", lw=0.6, ls=":")
    ax[0].set_xlabel("max ‖d_est − d‖ in the envelope (mm)")
    ax[0].set_ylabel("fraction of the envelope with |r| < 0.01")
    ax[1].set_xlabel("‖d̂_a1 − d_a1‖ (mm)")
    ax[1].set_ylabel("‖d̂_a2 − d_a2‖ (mm)")
    ax[2].set_xlabel("motion (seed index)")
    ax[2].set_ylabel("‖ξ̂_a1 − ξ_a1‖")
    ax[0].legend(fontsize=7)
    fig.suptitle(
        f"Clean references over {len(seeds)} random motions, {n} steps from zeros: SP-EKF (o), EKF (x), SP-EKF R_sp = 3 (^)"
    )
    p3 = save(fig, out_dir / "wki_full_motions.png")
    # the sparsity weight: accuracy against the primary parameters
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for j, rname in enumerate(refs):
        b = by_r_sp[rname]
        r_score = 10 * (1 - np.asarray(b["fraction_r_below_0_01"]))
        _plot_sweep(
            ax[0],
            r_sps,
            ((b["max_d_err_mm"], "o-", f"{rname} max ‖d_est − d‖"), (r_score, "s--", f"{rname} 10·(1 − frac |r|<0.01)")),
            f"C{j}",
        )
        _plot_sweep(
            ax[1], r_sps, ((b["d_a1_err_mm"], "o-", f"{rname} d_a1"), (b["d_a2_err_mm"], "s--", f"{rname} d_a2")), f"C{j}"
        )
    ax[0].set_xlabel("R_WKI,sp (1 = the text)")
    ax[0].set_ylabel("mm / score")
    ax[1].set_xlabel("R_WKI,sp")
    ax[1].set_ylabel("primary parameter error (mm)")
    for a in ax:
        a.legend(fontsize=7)
    fig.suptitle("SP-EKF: weaker sparsity fits reference 2 better but identifies d_a1, d_a2 worse")
    p4 = save(fig, out_dir / "wki_full_r_sp.png")
    # the filter's memory: its model over the second half, and a smaller Q on the lengths
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    q_long = int(np.argmin(q_lens))
    for j, rname in enumerate(refs):
        for vname, mk in (("spekf", "o-"), ("ekf", "x--")):
            c = cases[f"{rname}_clean_{vname}"]
            ax[0].plot(c["snapshot_steps"], c["snapshot_max_d_err_mm"], mk, color=f"C{j}", label=f"{rname} {vname}")
        b = by_q[rname]
        ax[0].plot(
            cases[f"{rname}_clean_spekf"]["snapshot_steps"], b["snapshot_max_d_err_mm"][q_long], "^:", color=f"C{j}",
            label=f"{rname} spekf, Q = {q_lens[q_long]:.0e} m²",
        )  # fmt: skip
        _plot_sweep(ax[1], q_lens, ((b["max_d_err_mm"], "o-", f"{rname} SP-EKF"),), f"C{j}")
        ax[1].axhline(batch[f"{rname}_l1"]["max_d_err_mm_in_envelope"], color=f"C{j}", ls=":", label=f"{rname} batch minimum")
        eq_lines = ((b["d_a1_err_equivalent_mm"], "o-", f"{rname} d_a1"), (b["d_a2_err_equivalent_mm"], "s--", f"{rname} d_a2"))
        _plot_sweep(ax[2], q_lens, eq_lines, f"C{j}")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("max ‖d_est − d‖ in the envelope (mm)")
    ax[1].set_xlabel("Q_WKI,p on lengths (m², 1e-10 = the text)")
    ax[1].set_ylabel("max ‖d_est − d‖ in the envelope (mm)")
    ax[2].set_xlabel("Q_WKI,p on lengths (m²)")
    ax[2].set_ylabel("error vs equivalent (mm)")
    for a in ax:
        a.legend(fontsize=7)
    fig.suptitle("With the text's Q the SP-EKF's model keeps moving; the same cost minimized over the whole record fits better")
    p5 = save(fig, out_dir / "wki_full_memory.png")
    return {
        "experiment": "wki-full",
        "quick": quick,
        "steps": n,
        "grid_step_deg": 10.0 if quick else 5.0,
        "equivalent": equivalent,
        "cases": cases,
        "motions": {"seeds": list(seeds), **per_motion},
        "r_sp_sweep": {"r_sp": list(r_sps), **by_r_sp},
        "cm_reading": cm,
        "q_length_sweep": {"q_length_m2": list(q_lens), **by_q},
        "batch_optimum": batch,
        "plots": [p1, p2, p3, p4, p5],
    }


# ----------------------------------------------------------------------------- wki-wkmt


def _wkmt_ik(R: Array, p: Array, guess: Array) -> Array:
    """WKMT joint angles ρ (6,) with forward kinematics (R, p), Newton from ``guess`` on the
    geometric Jacobian (errors in Frame A1: position, and the rotation vector ½ vee(Ω Rᵀ − R Ωᵀ),
    whose rate is J_ω ρ̇ near the solution)."""
    rho = guess.copy()
    for _ in range(200):
        Rc, pc, J = wkmt_jacobian(rho)
        E = Rc @ R.T
        err = np.concatenate([pc - p, 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])])
        if np.max(np.abs(err)) < 1e-12:
            break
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
    """WKI fed through the WKMT measurement path (Table 3.1, eq. 3.29-3.31: four encoders and two
    IMUs on a moving forearm) at 200 Hz with a 10 Hz low-pass, while the forearm attachment
    slides: d_a1 moves 1 cm over 60 s."""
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
    from scipy.signal import butter, lfilter, lfilter_zi  # ~2 s to import: only here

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
    # the two IMUs (sec. 3.2.3) give the orientations of A1 and A2 in the world: the forearm
    # wanders ±20° about each axis at 0.05-0.2 Hz and the hand is q_a1 ⊗ ξ_a,end; each IMU has
    # its own noise (σ = 2·10⁻³ per component)
    fore = quasi_periodic(np.random.default_rng(9), [list(np.linspace(0.05, 0.2, 4))] * 3, [np.radians(20.0)] * 3)(t).T
    q_a1 = np.array([geo.euler_zyx_to_quat(fore[k]) for k in range(n)])
    imus = [q_a1, np.array([geo.quat_mul(q_a1[k], xi_true[k]) for k in range(n)])]
    zi = lfilter_zi(b, a)
    enc_f = lfilter(b, a, enc_meas, axis=0, zi=zi[:, None] * enc_meas[0])[0]
    imu_f = []
    for q in imus:
        qm = np.array([geo.quat_normalize(v + noise.normal(0, 2e-3, 4)) for v in q])
        qm *= np.where(qm[:, :1] < 0.0, -1.0, 1.0)  # one hemisphere, so the low-pass sees no sign flips
        imu_f.append(lfilter(b, a, qm, axis=0, zi=zi[:, None] * qm[0])[0])
    cfg = WKIConfig(model="simplified", sparsity=False, rate_hz=fs)
    w = WristKinematicsIdentifier(cfg)
    est = np.zeros((n, 3))
    for k in range(n):
        xi_k, d_k = wkmt_measurement_two_imus(enc_f[k], imu_f[0][k], imu_f[1][k])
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
