"""``tawe experiment hardware-passive``: the passive suppression protocol of sec. 6.3.2 in
hardware mode — the engine's worker on the real drivers (dynamixel-sdk, pyserial) against the
emulated rig (tawe_lab.rig: the plant in real time behind the XM430 and sensor-board emulators).

Protocol (``examples/passive_position.toml``): servos in current-based position mode with
current limits 0.2 A and 0.15 A, goal = the SVR-VME estimate of their own rotations; the subject
has 3-4.4 Hz tremor and slow voluntary motion. Runs, each on the wall clock:

1. ``sim``: the same scenario headless (lock-step, no I/O) for reference;
2. ``rig_off``: the rig with the engine reading but never armed (the exoskeleton worn, unpowered);
3. ``rig_on``: armed and started at ``T_ON`` s;
4. ``cable``: started, then the servo cable pulled (the rig closes its pty) at ``T_UNPLUG`` s.

Metrics over [T_ON + 3 s, end] of the rig's truth trace (true wrist angles, servo joint angles,
servo torques): 3-12 Hz band power of the true wrist angle and of the servo angles, on against
off; voluntary tracking RMS; the servo torques against their current limits; for the cable, the
time from the rig closing its pty to this process seeing the first telemetry row in ESTOP (an
upper bound: the ring is polled every 5 ms) and the trip event.

This VM stalls for 10-100 ms now and then (docs/hardware.md), so the rig runs use
``tawe_lab.protocols.SHARED_HOST_SAFETY`` (``stale_frame_cycles = 10``, ``corrupt_frame_cycles =
10``, ``heartbeat_timeout_s = 0.5``) with ``overrun_limit = 50`` (``RIG_OVERRUN_LIMIT``: the
rig's pty round trips) instead of the defaults (3, 3, 5 and 0.1 s), and the servos' Bus Watchdog at 0.5 s instead of 0.1 s (a stall of the
worker longer than the watchdog stops the servos, which the engine then reports as a hardware
error and trips on — correct, but it ends the measurement); on the lab machine keep the defaults.
"""

from __future__ import annotations

import copy
import functools
import time
from pathlib import Path
from typing import Any

import numpy as np

from devices.dxl.control_table import MODELS
from devices.dxl.emulator import FaultCommand
from experiments.plotting import plt, save
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig, timing_summary
from tawe_engine.signals import band_power
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.example_scenarios import load_example
from tawe_lab.hardware import hardware_engine, warm_up_engine
from tawe_lab.protocols import SHARED_HOST_SAFETY
from tawe_lab.rig import emulated_rig
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import run_simulation

__all__ = ["run"]

EXAMPLE = "passive_position.toml"
FS = 250.0
T_ON = 3.0
VM_WATCHDOG_S = 0.5  # the servos' Bus Watchdog (default 0.1 s): this VM's worker stalls for > 100 ms at times
DOFS = ("wfe", "rud")


# On the emulated rig a cycle's two bus transactions go through ptys (kernel work items, the
# rig process) and take 3-4 ms at p99 (docs/hardware.md): runs of 25 late cycles, the shared-host
# limit, happen now and then with nothing wrong, more often on a loaded machine. The rig's runs
# allow the limit's ceiling, 50 late cycles in a row (200 ms); every other limit is the shared
# host's.
RIG_OVERRUN_LIMIT = 50


def _scenario(duration: float) -> dict[str, Any]:
    sc = load_example(EXAMPLE)
    sc["run"]["duration_s"] = duration
    sc["safety"] = {**sc.get("safety", {}), **SHARED_HOST_SAFETY, "overrun_limit": RIG_OVERRUN_LIMIT}
    return sc


def _rig_run(
    sc: dict[str, Any],
    seconds: float,
    *,
    arm: bool,
    fault_at: float | None = None,
    fault: FaultCommand | None = None,
) -> dict[str, Any]:
    """A run of the scenario on the emulated rig in hardware mode; at ``fault_at`` s the
    ``fault`` (default: the servo cable pulled) is injected, and ``fault_to_estop_s`` says how
    long after it the telemetry first showed ESTOP."""

    with emulated_rig(sc) as rig:
        w = EngineWorker(
            functools.partial(hardware_engine, sc, rig.servo_port, rig.board_port, watchdog_s=VM_WATCHDOG_S),
            WorkerConfig(spin_s=0.0005),  # the rig needs the other core's time more than the loop needs spinning
            warm_up=functools.partial(warm_up_engine, sc),
        )
        w.start()
        assert w.ring is not None
        reader = w.ring.reader(from_start=True)
        rows: list[np.ndarray] = []
        t0 = time.monotonic()
        injected: float | None = None
        safe_at: float | None = None
        armed = False
        try:
            while time.monotonic() - t0 < seconds:
                el = time.monotonic() - t0
                if arm and not armed and el >= T_ON:
                    w.wait_until_healthy(timeout_s=5.0)
                    w.command("arm")
                    w.command("start")
                    armed = True
                if fault_at is not None and injected is None and el >= fault_at:
                    injected = rig.fault(fault or FaultCommand("unplug"))
                got, _ = reader.read()
                if got.size:
                    rows.append(got)
                    if injected is not None and safe_at is None:
                        st = got[:, TELEMETRY.slices["engine_state"]][:, 0]
                        if np.any(st == EngineState.ESTOP.value):
                            safe_at = time.monotonic()
                time.sleep(0.005)
            events = w.events()
            stats = w.stats()
        finally:
            w.stop()
        trace = rig.stop()
    data = np.vstack(rows) if rows else np.empty((0, TELEMETRY.width))
    return {
        "trace": trace,
        "t_loop_start": t0 - rig.t0,  # rig (plant) time at which this run's clock started
        "telemetry": TELEMETRY.unpack(data),
        "events": events,
        "stats": stats,
        "timing": timing_summary(data) if data.size else {},
        "fault_to_estop_s": (safe_at - injected) if (safe_at is not None and injected is not None) else None,
    }


def _power(x: np.ndarray) -> dict[str, float]:
    return {d: float(band_power(x[:, j], FS)) for j, d in enumerate(DOFS)}


def _window(r: dict[str, Any], t_from: float) -> np.ndarray:
    """Rows of the rig trace from ``t_from`` s of this run's clock on."""
    t = r["trace"]["t_s"]
    return np.asarray(t >= r["t_loop_start"] + t_from)


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    prog = progress or (lambda d, t: None)
    T = 15.0 if quick else 30.0
    sc = _scenario(T + 30.0)  # the rig's plant may run longer than the measured window
    limits = tuple(sc["servos"]["current_limit_a"])
    kt = MODELS[1020].torque_constant_nm_per_a
    prog(0.0, 1.0)
    sim_sc = copy.deepcopy(sc)
    sim_sc["run"]["duration_s"] = T
    sim_sc["controller"]["exo_on_s"] = T_ON
    sim = run_simulation(parse_scenario(sim_sc)).summary
    prog(0.15, 1.0)
    off = _rig_run(sc, T, arm=False)
    prog(0.45, 1.0)
    on = _rig_run(sc, T, arm=True)
    prog(0.75, 1.0)
    cable = _rig_run(sc, min(T, 12.0), arm=True, fault_at=T_ON + 4.0)
    prog(0.98, 1.0)

    t_meas = T_ON + 3.0
    res: dict[str, Any] = {}
    for name, r in (("rig_off", off), ("rig_on", on)):
        tr = r["trace"]
        m = _window(r, t_meas)
        res[name] = {
            "wrist_band_power_rad2": _power(tr["rho_true_rad"][m]),
            "servo_band_power_rad2": _power(tr["q_servo_rad"][m]),
            "voluntary_tracking_rms_rad": {
                d: float(np.sqrt(np.mean((tr["rho_true_rad"][m, j] - tr["rho_intended_rad"][m, j]) ** 2)))
                for j, d in enumerate(DOFS)
            },
            "max_abs_servo_torque_nm": [float(v) for v in np.abs(tr["u_servo_nm"][m]).max(axis=0)],
            "trips": [e for e in r["events"] if e["kind"] == "trip"],
            "deadline_miss_fraction": r["stats"].get("deadline_miss_fraction"),
            "cycle_us_p50": r["timing"].get("compute_us_p50"),
            "cycle_us_p99": r["timing"].get("compute_us_p99"),
        }
    po, pn = res["rig_off"], res["rig_on"]
    reduction = {d: 1.0 - pn["wrist_band_power_rad2"][d] / po["wrist_band_power_rad2"][d] for d in DOFS}
    servo_reduction = {d: 1.0 - pn["servo_band_power_rad2"][d] / po["servo_band_power_rad2"][d] for d in DOFS}
    tel = on["telemetry"]
    frames = np.diff(tel["frame_seq"]) if tel["frame_seq"].size > 1 else np.zeros(0)
    cable_trips = [e for e in cable["events"] if e["kind"] == "trip"]
    plots = _plots(out_dir, off, on, t_meas, limits, kt)
    return {
        "experiment": "hardware-passive",
        "quick": quick,
        "duration_s": T,
        "exo_on_s": T_ON,
        "measured_from_s": t_meas,
        "current_limits_a": list(limits),
        "torque_limits_nm": [kt * v for v in limits],
        "sim_tremor_power_reduction": sim["tremor_power_reduction"],
        "sim_voluntary_tracking_rms_rad": sim["voluntary_tracking_rms_rad"],
        "sim_max_abs_servo_current_a": sim["max_abs_servo_current_a"],
        "tremor_power_reduction": reduction,
        "servo_tremor_power_reduction": servo_reduction,
        "rig_off": po,
        "rig_on": pn,
        "cycles_without_new_frame_fraction": float(np.mean(frames == 0)) if frames.size else None,
        "cycles_with_two_or_more_frames_fraction": float(np.mean(frames >= 2)) if frames.size else None,
        "cable_pull": {
            "unplug_to_estop_s": cable["fault_to_estop_s"],
            "reached_safe_state": bool(cable_trips),
            "trip": cable_trips[0] if cable_trips else None,
        },
        "safety_overrides_for_this_vm": {**SHARED_HOST_SAFETY, "bus_watchdog_s": VM_WATCHDOG_S},
        "plots": plots,
    }


def _plots(
    out_dir: Path, off: dict[str, Any], on: dict[str, Any], t_meas: float, limits: tuple[float, ...], kt: float
) -> list[str]:
    fig, ax = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    for col, d in enumerate(DOFS):
        for r, lab in ((off, "exo off"), (on, "exo on (position mode)")):
            tr = r["trace"]
            t = tr["t_s"] - r["t_loop_start"]
            ax[0, col].plot(t, np.degrees(tr["rho_true_rad"][:, col]), lw=0.7, label=lab)
            ax[1, col].plot(t, np.degrees(tr["q_servo_rad"][:, col]), lw=0.7, label=lab)
        tr = on["trace"]
        t = tr["t_s"] - on["t_loop_start"]
        ax[0, col].plot(t, np.degrees(tr["rho_intended_rad"][:, col]), "k--", lw=0.8, label="intended")
        ax[2, col].plot(t, tr["u_servo_nm"][:, col], lw=0.7, label="servo torque")
        ax[2, col].axhline(kt * limits[col], color="r", lw=0.8, ls=":", label="current limit × k_t")
        ax[2, col].axhline(-kt * limits[col], color="r", lw=0.8, ls=":")
        ax[0, col].set_title(f"{d.upper()}: true wrist angle (deg)")
        ax[1, col].set_title(f"servo {col + 1} angle (deg)")
        ax[2, col].set_title(f"servo {col + 1} torque (N·m)")
        ax[2, col].set_xlabel("t (s)")
        for a in ax[:, col]:
            a.axvline(T_ON, color="g", lw=0.8)
    ax[0, 0].legend(fontsize=7)
    ax[2, 0].legend(fontsize=7)
    fig.suptitle("Passive suppression in current-based position mode on the emulated rig (cf. Fig. 6.18)")
    fig.tight_layout()
    return [save(fig, out_dir / "hardware_passive.png")]
