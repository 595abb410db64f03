"""Headless simulation of a scenario through the full engine (tawe_engine.pipeline): the
simulated plant (devices.sim_plant) at plant_rate_hz, the 250 Hz pipeline in lock-step.

The scenario's controller is armed at the first cycle and started at ``exo_on_s``; when it is
not ``off`` the same scenario and seed also run with the exoskeleton off, and the summary
compares the two over the segment [exo_on_s + 2 s, end] (docs/cli.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from devices.sim_plant import SimulatedTawe
from tawe_engine.control.controllers import ControllerConfig, shaping_config
from tawe_engine.control.reference import ReferenceConfig, TrajectoryConfig
from tawe_engine.dynamics.plant import Excitation, PlantConfig, TawePlant, TremorComponent, UserPIDGains
from tawe_engine.dynamics.reduced import neutral_inertia
from tawe_engine.errors import ConfigError
from tawe_engine.estimation.wki import WKIConfig
from tawe_engine.geometry import euler_zyx_to_quat
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams
from tawe_engine.pipeline import DEFAULT_IORAC, Pipeline, PipelineConfig
from tawe_engine.runtime.engine import Engine, HeadlessResult, run_headless
from tawe_engine.safety import TAWE_SERVO_TORQUE_CONSTANTS_NM_A, SafetyLimits, effective_current_limit_a
from tawe_engine.signals import TREMOR_BAND_HZ, band_power, band_rms, median_psd, quasi_periodic
from tawe_engine.states import EngineState
from tawe_lab.config_schema import engine_values
from tawe_lab.scenario import Scenario, parse_scenario

__all__ = [
    "ENCODER_LSB_RAD",
    "SimResult",
    "Simulation",
    "build_engine",
    "build_simulation",
    "device_params",
    "pipeline_config",
    "run_scenario",
    "run_simulation",
]

Array = NDArray[np.float64]
ENCODER_LSB_RAD = 2.0 * math.pi / 4096.0  # 12-bit absolute encoders
DEFAULT_ENCODER_NOISE_RAD = ENCODER_LSB_RAD
DEFAULT_GYRO_NOISE_RADS = 0.01
DEFAULT_ACCEL_NOISE_MS2 = 0.05
DEFAULT_CURRENT_NOISE_A = 2 * 2.69e-3  # two units of the XM430's Present Current
DOFS = ("wfe", "rud")
ANALYSIS_DELAY_S = 2.0
FLOOR_BAND_HZ = (6.5, 20.0)  # broadband_floor_ratio: the band above the tremor peaks of the examples
FLOOR_GUARD_HZ = 0.3  # ... leaving out each tremor component's range ± this
U_HF_HZ = 15.0  # u_exo_hf_rms_nm: the servo torques' content above this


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
    current_sigma: float
    current_rng: np.random.Generator


def _noise_level(v: bool | float, default: float) -> float:
    if isinstance(v, bool):
        return default if v else 0.0
    return float(v)


# the wrist model the engine assumes when the scenario names none (the WKI's nominal start,
# c_ξ = 1, is this model): the subject's own is the plant's secret, like its straps and hand
NOMINAL_WRIST_MODEL = "frtw"


def engine_wrist_model(sc: Scenario) -> str:
    """The wrist model of the controller's model: ``controller.wrist_model`` if given, else the
    subject's with known kinematics (sec. 4.4.2), else :data:`NOMINAL_WRIST_MODEL`."""
    if sc.controller.wrist_model is not None:
        return sc.controller.wrist_model
    return sc.subject.wrist_model if sc.estimation.kinematics == "known" else NOMINAL_WRIST_MODEL


def device_params(sc: Scenario) -> TaweParams:
    """What the engine may know: the published subject on the exoskeleton as built (its
    Euler-joint offsets); the subject's own kinematics and hand are the plant's secret."""
    p = TaweParams()
    ex = sc.exoskeleton
    if ex.d_y_m is not None or ex.d_x_m is not None:
        p = p.with_offsets(d_y=p.l23 if ex.d_y_m is None else ex.d_y_m, d_x=p.l24 if ex.d_x_m is None else ex.d_x_m)
    return p


def build_simulation(sc: Scenario) -> Simulation:
    """Turn a validated scenario into a ready-to-run plant (seeded)."""
    # the current sensor draws from a fourth stream: the first three (and so every earlier
    # result) are those of spawn(3)
    seeds = np.random.SeedSequence(sc.run.seed).spawn(4)
    rng_vol, rng_trem, rng_noise, rng_current = (np.random.default_rng(s) for s in seeds)
    p = device_params(sc)
    s = sc.subject
    if s.hand_mass_kg is not None or s.hand_inertia_kgm2 is not None:
        p = p.with_hand(mass=s.hand_mass_kg, inertia=s.hand_inertia_kgm2)
    if s.d_a1_m is not None:
        p = replace(p, l11=s.d_a1_m)
    if s.d_a2_m is not None:
        p = replace(p, l12=s.d_a2_m)
    if s.wrist_damping_nms is not None:
        p = replace(p, b_wrist=s.wrist_damping_nms)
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
        current_sigma=_noise_level(n.current, DEFAULT_CURRENT_NOISE_A),
        current_rng=rng_current,
    )


def servo_mode(sc: Scenario) -> str:
    """The servos' operating mode the scenario's controller needs."""
    return "position" if sc.controller.kind == "servo_position" else "current"


def check_feedback_shaping(sc: Scenario, *, simulated: bool = True) -> None:
    """The engine's check of a shaped feedback (tawe_engine.control.loop_model: the nominal loop
    must keep 3 dB of gain margin) before any worker starts: a ConfigError on
    controller.fb_peak_gain_db. Nothing to do for an unshaped feedback (the default) or no feedback."""
    c = sc.controller
    if (
        c.kind not in ("pd", "smc", "iorac")
        or shaping_config(replace(DEFAULT_IORAC, **engine_values(c, ControllerConfig))).identity
    ):
        return
    pipeline_config(build_simulation(sc) if simulated else sc)  # PipelineConfig runs the check


def pipeline_config(sim: Simulation | Scenario) -> PipelineConfig:
    """The engine configuration a scenario asks for.

    With ``estimation.kinematics = "identified"`` (default) the controller's model and the WKI's
    "nominal" initial guess use :func:`device_params` (published subject geometry), so a subject
    whose kinematics differ (``[subject]`` d_a1_m, d_a2_m) is identified, not given. With
    ``"known"`` both use the subject's true geometry and the EKF does not update (sec. 4.4.2's
    first case). ``controller.reference = "intended"`` makes the controller track the scenario's
    voluntary trajectory itself (sec. 4.4.2: r_y defined in advance) instead of the VME's estimate.
    Both need the simulated plant: given only a Scenario (hardware mode) they are refused."""
    sc = sim.scenario if isinstance(sim, Simulation) else sim
    fs = sc.run.control_rate_hz
    known = sc.estimation.kinematics == "known"
    if not isinstance(sim, Simulation):
        if known:
            raise ConfigError("known kinematics exist only in simulation", field="estimation.kinematics")
        if sc.controller.reference == "intended":
            raise ConfigError("the intended trajectory exists only in simulation", field="controller.reference")
    p = sim.plant.params if known and isinstance(sim, Simulation) else device_params(sc)
    c = sc.controller
    freqs: tuple[float, ...] = ()
    phase: tuple[float, ...] = ()
    if c.active:
        lo, hi = c.bmflc_band_hz
        n = math.floor((hi - lo) / c.bmflc_step_hz + 1e-9) + 1
        freqs = tuple(float(lo + k * c.bmflc_step_hz) for k in range(n))
        if c.phase_compensation:
            phase = neutral_inertia(p, WristModel(engine_wrist_model(sc)))  # M_ct with the nominal hand
    law: Literal["pd", "smc", "iorac", "transparent"] = c.kind if c.kind in ("pd", "smc", "transparent") else "iorac"  # type: ignore[assignment]
    control = replace(
        DEFAULT_IORAC,
        kind=law,
        dt=1.0 / fs,
        bmflc_freqs_hz=freqs,
        bmflc_phase_inertia=phase,
        **engine_values(c, ControllerConfig),
    )
    e = sc.estimation
    wki = WKIConfig(model=e.wki_model, sparsity=e.wki_sparsity, rate_hz=fs, p0_attachment_m2=e.wki_prior_length_m**2)
    if e.wki_initial_guess == "nominal" or known:
        wki = replace(
            wki,
            xi_a1_0=tuple(float(v) for v in euler_zyx_to_quat(p.rf1Dev)),  # type: ignore[arg-type]
            d_a1_0=tuple(float(v) for v in p.l11),  # type: ignore[arg-type]
            d_a2_0=tuple(float(v) for v in p.l12),  # type: ignore[arg-type]
            c_xi_0=1.0 if engine_wrist_model(sc) == "frtw" else 0.0,
        )
    trajectory = None
    if c.reference == "intended":
        assert isinstance(sim, Simulation)
        ex = sim.excitation
        trajectory = TrajectoryConfig(
            freq_hz=_nested(ex.ref_freq_hz), a=_nested(ex.ref_a), b=_nested(ex.ref_b), offset=tuple(map(float, ex.ref_offset))
        )
    return PipelineConfig(
        rate_hz=fs,
        controller_kind=c.kind,
        control=control,
        params=p,
        wrist_model=engine_wrist_model(sc),
        wki=wki,
        vme=e.vme,
        reference=ReferenceConfig(rate_hz=fs),
        safety=scenario_limits(sc),
        tilt=replace(PipelineConfig().tilt, rate_hz=fs),
        servo_reference=replace(PipelineConfig().servo_reference, rate_hz=fs),
        **engine_values(c, PipelineConfig),
        **engine_values(e, PipelineConfig),
        wki_adapt=not known,
        trajectory=trajectory,
    )


def _nested(a: Array) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(a))


def scenario_limits(sc: Scenario) -> SafetyLimits:
    """The engine's limits from the scenario's [safety]."""
    return SafetyLimits(**engine_values(sc.safety, SafetyLimits))


def servo_current_limits(sc: Scenario) -> tuple[float, ...]:
    """The Current Limit each servo is given (A): ``[servos] current_limit_a`` bounded by the
    scenario's ``torque_max_nm`` (|I| k_t ≤ τ_max), so the servos themselves cannot exceed the
    torque ceiling in any mode (in servo-position mode their loop, not the engine, sets the force).
    The register is written at configuration; a later, tighter torque_max_nm is held by the
    supervisor's measured-torque trip."""
    torque_max = scenario_limits(sc).torque_max_nm
    return effective_current_limit_a(tuple(sc.servos.current_limit_a), torque_max, TAWE_SERVO_TORQUE_CONSTANTS_NM_A)


def build_engine(sim: Simulation, config: PipelineConfig | None = None) -> Engine:
    """The engine wired to the simulated plant (sensors, servos, truth)."""
    sc = sim.scenario
    dev = SimulatedTawe(
        sim.plant,
        sim.excitation,
        plant_steps_per_cycle=round(sc.run.plant_rate_hz / sc.run.control_rate_hz),
        rng=sim.noise_rng,
        encoder_sigma_rad=sim.encoder_sigma,
        gyro_sigma_rad_s=sim.gyro_sigma,
        accel_sigma_m_s2=sim.accel_sigma,
        servo_mode=servo_mode(sc),
        current_limit_a=servo_current_limits(sc),  # type: ignore[arg-type]
        current_sigma_a=sim.current_sigma,
        current_rng=sim.current_rng,
    )
    pipe = Pipeline(config or pipeline_config(sim))
    return Engine(pipe, dev.sensors, dev.servos, plant=dev)


def engine_for_scenario(data: dict[str, Any]) -> Engine:
    """Picklable set-up for the engine worker: scenario mapping -> engine on the simulated plant."""

    return build_engine(build_simulation(parse_scenario(data)))


def schedule_for(sc: Scenario) -> dict[int, list[tuple[str, object]]]:
    """Arm after the first cycle, start at exo_on_s (controller kinds other than off)."""
    if sc.controller.kind == "off":
        return {}
    fs = sc.run.control_rate_hz
    k_on = max(2, round(sc.controller.exo_on_s * fs))
    return {1: [("command", "arm")], k_on: [("command", "start")]}


@dataclass
class SimResult:
    """Per-cycle telemetry (n rows at the control rate), events and the JSON summary."""

    run: HeadlessResult
    summary: dict[str, object]
    baseline: HeadlessResult | None = None

    @property
    def arrays(self) -> dict[str, Array]:
        return self.run.channels()

    def save_samples(self, path: str | Path) -> None:
        arrs: dict[str, Any] = dict(self.run.channels())
        if self.baseline is not None:
            arrs["baseline_sim_rho_true_rad"] = self.baseline.channels()["sim_rho_true_rad"]
        np.savez_compressed(Path(path), **arrs)


def run_scenario(sc: Scenario, progress: Any = None, *, offset: float = 0.0, total: float | None = None) -> HeadlessResult:
    """One headless run of a scenario (no baseline); ``progress(offset + done_s, total)``."""
    total = sc.run.duration_s if total is None else total
    sim = build_simulation(sc)
    eng = build_engine(sim)
    n = math.floor(sc.run.duration_s * sc.run.control_rate_hz + 1e-9)

    def prog(done: float, tot: float) -> None:
        if progress is not None:
            progress(offset + done, total)

    return run_headless(eng, n, schedule=schedule_for(sc), progress=prog)


def run_simulation(sim_or_scenario: Simulation | Scenario, *, progress: Any = None) -> SimResult:
    """Run to the scenario's duration (and the exo-off baseline when a controller is on);
    ``progress(done_s, total_s)`` is called as it goes."""
    sc = sim_or_scenario.scenario if isinstance(sim_or_scenario, Simulation) else sim_or_scenario
    with_baseline = sc.controller.kind != "off"
    total = sc.run.duration_s * (2 if with_baseline else 1)
    res = run_scenario(sc, progress, offset=0.0, total=total)
    base = None
    if with_baseline:
        off = sc.model_copy(update={"controller": sc.controller.model_copy(update={"kind": "off", "active": False})})
        base = run_scenario(off, progress, offset=sc.run.duration_s, total=total)
    return SimResult(run=res, summary=summarize(sc, res, base), baseline=base)


def summarize(sc: Scenario, res: HeadlessResult, base: HeadlessResult | None) -> dict[str, object]:
    fs = sc.run.control_rate_hz
    ch = res.channels()
    t = ch["t_s"]
    n = t.size
    t0 = sc.controller.exo_on_s + ANALYSIS_DELAY_S
    seg = t >= t0 - 1e-9
    if int(np.sum(seg)) < 8:
        raise ConfigError(
            "the analysis segment after exo_on_s + 2 s is too short (need ≥ 8 samples)", field="controller.exo_on_s"
        )
    rho = ch["sim_rho_true_rad"]
    intended = ch["sim_rho_intended_rad"]
    est = ch["rho_rad"]
    u = ch["u_out_nm"]
    comp = ch["compute_s"]
    p_on = {d: band_power(rho[seg, j], fs) for j, d in enumerate(DOFS)}
    summary: dict[str, object] = {
        "scenario": {
            "wrist_model": sc.subject.wrist_model,
            "controller": sc.controller.kind,
            "active": sc.controller.active,
            "seed": sc.run.seed,
        },
        "duration_s": n / fs,
        "samples": n,
        "plant_rate_hz": sc.run.plant_rate_hz,
        "control_rate_hz": fs,
        "analysis_window_s": [float(t0), n / fs],
        "tremor_band_hz": list(TREMOR_BAND_HZ),
        "tremor_band_power_rad2": p_on,
        "rms_rad": {d: float(np.sqrt(np.mean(rho[seg, j] ** 2))) for j, d in enumerate(DOFS)},
        "voluntary_tracking_rms_rad": {
            d: float(np.sqrt(np.mean((rho[seg, j] - intended[seg, j]) ** 2))) for j, d in enumerate(DOFS)
        },
        "wki_rho_error_rms_rad": {d: float(np.sqrt(np.mean((est[seg, j] - rho[seg, j]) ** 2))) for j, d in enumerate(DOFS)},
        "max_abs_u_exo_nm": float(np.max(np.abs(u))),
        "servo_mode": servo_mode(sc),
        "effective_current_limit_a": list(servo_current_limits(sc)),
        "max_abs_servo_current_a": [float(v) for v in np.nanmax(np.abs(ch["servo_current_a"]), axis=0)]
        if np.any(np.isfinite(ch["servo_current_a"]))
        else [0.0, 0.0],
        "max_abs_u_user_nm": float(np.max(np.abs(ch["sim_u_user_nm"]))),
        "max_constraint_residual": float(np.max(ch["sim_constraint_residual"])),
        "cycle_us_p50": float(np.percentile(comp, 50) * 1e6),
        "cycle_us_p99": float(np.percentile(comp, 99) * 1e6),
        "final_engine_state": _state_name(ch["engine_state"][-1]),
        "trips": [e for e in res.events if e["kind"] == "trip"],
        "events": len(res.events),
        "realtime_factor": (n / fs) / res.wall_s if res.wall_s > 0 else float("inf"),
        "wall_time_s": res.wall_s,
    }
    # the actuation's high-frequency content: what a subject feels as vibration (issue #23)
    summary["u_exo_hf_rms_nm"] = max(band_rms(u[seg, j], fs, (U_HF_HZ, fs / 2)) for j in range(u.shape[1]))
    if base is not None:
        rb = base.channels()["sim_rho_true_rad"]
        p_off = {d: band_power(rb[seg, j], fs) for j, d in enumerate(DOFS)}
        # the broadband floor between the tremor peaks, exo on over exo off (issue #23)
        peaks = [(tr.freq_hz - tr.sweep_hz - FLOOR_GUARD_HZ, tr.freq_hz + tr.sweep_hz + FLOOR_GUARD_HZ) for tr in sc.tremor]
        floor_on = {d: median_psd(rho[seg, j], fs, FLOOR_BAND_HZ, peaks) for j, d in enumerate(DOFS)}
        floor_off = {d: median_psd(rb[seg, j], fs, FLOOR_BAND_HZ, peaks) for j, d in enumerate(DOFS)}
        summary["broadband_floor_ratio"] = {d: _ratio(floor_on[d], floor_off[d]) for d in DOFS}
        # the two floors themselves: the exo-off one of the noise-free simulated subject is ~1e-13
        # rad²/Hz, so the ratio mostly measures the exo-on floor (docs/control.md)
        summary["broadband_floor_rad2_hz"] = floor_on
        summary["baseline_broadband_floor_rad2_hz"] = floor_off
        summary["baseline_tremor_band_power_rad2"] = p_off
        summary["tremor_power_reduction"] = {d: (1.0 - p_on[d] / p_off[d]) if p_off[d] > 0 else None for d in DOFS}
        summary["baseline_voluntary_tracking_rms_rad"] = {
            d: float(np.sqrt(np.mean((rb[seg, j] - base.channels()["sim_rho_intended_rad"][seg, j]) ** 2)))
            for j, d in enumerate(DOFS)
        }
    return summary


def _ratio(a: float, b: float) -> float | None:
    return a / b if b > 0 else None


def _state_name(v: float) -> str:
    return EngineState(int(v)).name.lower()
