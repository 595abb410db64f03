"""Headless simulation of a scenario: the plant at plant_rate_hz, sampled at control_rate_hz.

In this stage the exoskeleton is worn but unpowered (controller kind ``off``); the engine
pipeline with controllers replaces the zero servo command later (issues 5-6). Outputs are the
JSON summary of docs/cli.md and optionally the per-cycle arrays (``--samples OUT.npz``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent, UserPIDGains
from tawe_engine.errors import ConfigError
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams
from tawe_engine.signals import TREMOR_BAND_HZ, band_power, quasi_periodic
from tawe_lab.scenario import Scenario

__all__ = ["ENCODER_LSB_RAD", "SimResult", "Simulation", "build_simulation", "run_simulation"]

Array = NDArray[np.float64]
ENCODER_LSB_RAD = 2.0 * math.pi / 4096.0  # 12-bit absolute encoders
DEFAULT_ENCODER_NOISE_RAD = ENCODER_LSB_RAD
DEFAULT_GYRO_NOISE_RADS = 0.01
DEFAULT_ACCEL_NOISE_MS2 = 0.05
DOFS = ("wfe", "rud")


@dataclass
class Simulation:
    """Everything needed to run a scenario: the plant and its excitation."""

    scenario: Scenario
    plant: TawePlant
    excitation: Excitation
    noise_rng: np.random.Generator
    encoder_sigma: float
    gyro_sigma: float
    accel_sigma: float


def _noise_level(v: bool | float, default: float) -> float:
    if isinstance(v, bool):
        return default if v else 0.0
    return float(v)


def build_simulation(sc: Scenario) -> Simulation:
    """Turn a validated scenario into a ready-to-run plant (seeded)."""
    if sc.controller.kind != "off":
        raise ConfigError(
            f"controller kind {sc.controller.kind!r} is not available yet: this build simulates the "
            'unpowered exoskeleton only (kind = "off")',
            field="controller.kind",
        )
    seeds = np.random.SeedSequence(sc.run.seed).spawn(3)
    rng_vol, rng_trem, rng_noise = (np.random.default_rng(s) for s in seeds)
    p = TaweParams()
    s = sc.subject
    if s.hand_mass_kg is not None or s.hand_inertia_kgm2 is not None:
        p = p.with_hand(mass=s.hand_mass_kg, inertia=s.hand_inertia_kgm2)
    if s.d_a1_m is not None:
        p = replace(p, l11=s.d_a1_m)
    if s.d_a2_m is not None:
        p = replace(p, l12=s.d_a2_m)
    if s.wrist_damping_nms is not None:
        p = replace(p, b_wrist=s.wrist_damping_nms)
    ex = sc.exoskeleton
    if ex.d_y_m is not None or ex.d_x_m is not None:
        p = p.with_offsets(d_y=p.l23 if ex.d_y_m is None else ex.d_y_m, d_x=p.l24 if ex.d_x_m is None else ex.d_x_m)
    wrist = WristModel(s.wrist_model, radii_m=s.ellipsoid_radii_m) if s.ellipsoid_radii_m else WristModel(s.wrist_model)
    v = sc.voluntary
    ref = quasi_periodic(rng_vol, [list(v.freq_hz[0]), list(v.freq_hz[1])], list(v.amplitude_rad))
    tremor = tuple(
        TremorComponent(
            dof=DOFS.index(c.dof),
            freq_hz=c.freq_hz,
            amplitude_nm=c.amplitude_nm,
            sweep_hz=c.sweep_hz,
            sweep_period_s=c.sweep_period_s,
            phase_rad=float(rng_trem.uniform(0.0, 2.0 * math.pi)) if c.phase_rad is None else c.phase_rad,
        )
        for c in sc.tremor
    )
    be = sc.base_excitation
    k = len(be.freq_hz)
    exc = Excitation(
        ref_freq_hz=ref.freq_hz,
        ref_a=ref.a,
        ref_b=ref.b,
        ref_offset=np.asarray(v.offset_rad),
        tremor=tremor,
        base_freq_hz=np.tile(np.asarray(be.freq_hz, dtype=float), (3, 1)),
        base_a=np.repeat(np.asarray(be.amplitude_m_s2, dtype=float)[:, None] / k, k, axis=1),
        base_b=np.zeros((3, k)),
    )
    g = s.user_pid
    cfg = PlantConfig(rate_hz=sc.run.plant_rate_hz, user_pid=UserPIDGains(kp=g.kp, ki=g.ki, kd=g.kd))
    plant = TawePlant(p, wrist, config=cfg, excitation=exc)
    r0, rd0, _ = exc.reference(0.0)
    plant.reset(r0 + np.asarray(s.initial_rho_rad), rd0)
    n = sc.noise
    return Simulation(
        scenario=sc,
        plant=plant,
        excitation=exc,
        noise_rng=rng_noise,
        encoder_sigma=_noise_level(n.encoder, DEFAULT_ENCODER_NOISE_RAD),
        gyro_sigma=_noise_level(n.imu, DEFAULT_GYRO_NOISE_RADS),
        accel_sigma=_noise_level(n.imu, DEFAULT_ACCEL_NOISE_MS2) * (10.0 if not isinstance(n.imu, bool) else 1.0),
    )


@dataclass
class SimResult:
    """Per-cycle arrays (n samples at the control rate) and the JSON summary."""

    arrays: dict[str, Array]
    summary: dict[str, object]

    def save_samples(self, path: str | Path) -> None:
        np.savez_compressed(Path(path), **self.arrays)  # type: ignore[arg-type]


def run_simulation(sim: Simulation, *, progress: object | None = None) -> SimResult:
    """Run to the scenario's duration; ``progress(done_s, total_s)`` is called each 0.5 s."""
    sc = sim.scenario
    pl = sim.plant
    fs = sc.run.control_rate_hz
    sub = round(sc.run.plant_rate_hz / fs)
    n = math.floor(sc.run.duration_s * fs + 1e-9)
    t = np.zeros(n)
    rho = np.zeros((n, 2))
    rho_ref = np.zeros((n, 2))
    q_exo = np.zeros((n, 6))
    enc = np.zeros((n, 6))
    gyro = np.zeros((n, 3))
    accel = np.zeros((n, 3))
    u_user = np.zeros((n, 2))
    u_tremor = np.zeros((n, 2))
    u_exo = np.zeros((n, 2))
    psi = np.zeros(n)
    i_imu = pl.tree.index["arm_imu2"]
    gvec = np.array([0.0, 0.0, -pl.params.g])
    rng = sim.noise_rng
    every = max(1, int(0.5 * fs))
    wall0 = time.perf_counter()
    for k in range(n):
        pl.evaluate()  # fills user/tremor torques and kinematics at the sample instant
        t[k] = pl.t
        rho[k] = pl.q[:2]
        rho_ref[k] = sim.excitation.reference(pl.t)[0]
        q_exo[k] = pl.q[2:8]
        u_user[k] = pl.user_torque
        u_tremor[k] = pl.tremor_torque
        psi[k] = float(np.max(np.abs(pl.constraint_residual)))
        R = pl.data.R[i_imu]
        gyro[k] = R.T @ pl.data.w[i_imu]
        accel[k] = R.T @ (pl.data.av[i_imu] - gvec)  # quasi-static specific force (q̈ = 0 part)
        u = np.zeros(2)  # controller "off": the servos are unpowered
        u_exo[k] = u
        pl.set_inputs(u_act=u)
        pl.step(sub)
        if progress is not None and (k + 1) % every == 0:
            progress((k + 1) / fs, n / fs)  # type: ignore[operator]
    wall = time.perf_counter() - wall0
    if sim.encoder_sigma > 0.0:
        enc = q_exo + rng.normal(0.0, sim.encoder_sigma, q_exo.shape)
    else:
        enc = q_exo.copy()
    enc = np.round(enc / ENCODER_LSB_RAD) * ENCODER_LSB_RAD
    if sim.gyro_sigma > 0.0:
        gyro = gyro + rng.normal(0.0, sim.gyro_sigma, gyro.shape)
    if sim.accel_sigma > 0.0:
        accel = accel + rng.normal(0.0, sim.accel_sigma, accel.shape)
    arrays = {
        "t_s": t,
        "rho_rad": rho,
        "rho_voluntary_rad": rho_ref,
        "q_exo_rad": q_exo,
        "encoder_rad": enc,
        "gyro_rad_s": gyro,
        "accel_m_s2": accel,
        "u_user_nm": u_user,
        "u_tremor_nm": u_tremor,
        "u_exo_nm": u_exo,
        "constraint_residual": psi,
    }
    seg = t >= sc.controller.exo_on_s
    if np.sum(seg) < 8:
        raise ConfigError("the analysis segment after exo_on_s is too short (need ≥ 8 samples)", field="controller.exo_on_s")
    summary: dict[str, object] = {
        "scenario": {"wrist_model": sc.subject.wrist_model, "controller": sc.controller.kind, "seed": sc.run.seed},
        "duration_s": n / fs,
        "samples": n,
        "plant_rate_hz": sc.run.plant_rate_hz,
        "control_rate_hz": fs,
        "analysis_window_s": [float(sc.controller.exo_on_s), n / fs],
        "tremor_band_hz": list(TREMOR_BAND_HZ),
        "tremor_band_power_rad2": {d: band_power(rho[seg, j], fs) for j, d in enumerate(DOFS)},
        "rms_rad": {d: float(np.sqrt(np.mean(rho[seg, j] ** 2))) for j, d in enumerate(DOFS)},
        "voluntary_tracking_rms_rad": {
            d: float(np.sqrt(np.mean((rho[seg, j] - rho_ref[seg, j]) ** 2))) for j, d in enumerate(DOFS)
        },
        "max_abs_u_exo_nm": float(np.max(np.abs(u_exo))),
        "max_abs_u_user_nm": float(np.max(np.abs(u_user))),
        "max_constraint_residual": float(np.max(psi)),
        "realtime_factor": (n / fs) / wall if wall > 0 else float("inf"),
        "wall_time_s": wall,
    }
    return SimResult(arrays=arrays, summary=summary)
