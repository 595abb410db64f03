"""The fixed layout of one telemetry frame: one float64 row per cycle (DESIGN.md §2).

Channels have names, units and widths; :data:`TELEMETRY` gives each a slice into the row. The
pipeline fills its channels, the runtime fills timing and (in simulation) the ``sim_*`` truth
channels, which are NaN otherwise. The layout is versioned: consumers check
``TelemetryLayout.signature`` before reading a ring buffer or a stored run.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["TELEMETRY", "Channel", "TelemetryLayout"]


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    width: int = 1
    doc: str = ""


class TelemetryLayout:
    """Offsets of each channel in the row; ``row()`` makes a NaN-filled row."""

    def __init__(self, channels: tuple[Channel, ...]) -> None:
        self.channels = channels
        self.slices: dict[str, slice] = {}
        k = 0
        for c in channels:
            if c.name in self.slices:
                raise ValueError(f"duplicate telemetry channel {c.name}")
            self.slices[c.name] = slice(k, k + c.width)
            k += c.width
        self.width = k
        text = ";".join(f"{c.name}:{c.unit}:{c.width}" for c in channels)
        self.signature = hashlib.sha256(text.encode()).hexdigest()[:16]

    def row(self) -> NDArray[np.float64]:
        return np.full(self.width, np.nan)

    def column_names(self) -> list[str]:
        """Flat column names, ``name`` or ``name[i]`` for wide channels (CSV headers)."""
        out: list[str] = []
        for c in self.channels:
            out.extend([c.name] if c.width == 1 else [f"{c.name}[{i}]" for i in range(c.width)])
        return out

    def unpack(self, rows: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Rows (n, width) -> {channel: (n,) or (n, width)}."""
        out: dict[str, NDArray[np.float64]] = {}
        for c in self.channels:
            s = rows[:, self.slices[c.name]]
            out[c.name] = s[:, 0] if c.width == 1 else s
        return out


TELEMETRY = TelemetryLayout(
    (
        Channel("t_s", "s", 1, "engine time (cycle × nominal period)"),
        Channel("cycle", "1"),
        Channel("engine_state", "1", 1, "EngineState value"),
        Channel("period_s", "s", 1, "measured time since the previous cycle start"),
        Channel("compute_s", "s", 1, "time spent in the cycle (read → write)"),
        Channel("jitter_s", "s", 1, "cycle start minus its deadline"),
        Channel("frame_seq", "1"),
        Channel("encoders_rad", "rad", 6),
        Channel("gyro_rad_s", "rad/s", 3),
        Channel("accel_m_s2", "m/s^2", 3),
        Channel("g_dir", "1", 3, "gravity direction in the IMU frame (tilt fusion)"),
        Channel("rho_rad", "rad", 2, "y: wrist angles from the WKI [wfe, rud]"),
        Channel("rho_dot_rad_s", "rad/s", 2),
        Channel("y_vol_rad", "rad", 2, "VME voluntary estimate"),
        Channel("r_rad", "rad", 2, "reference (eq. 5.3)"),
        Channel("r_dot_rad_s", "rad/s", 2),
        Channel("r_ddot_rad_s2", "rad/s^2", 2),
        Channel("u_cmd_nm", "N·m", 2, "controller output before the supervisor"),
        Channel("u_out_nm", "N·m", 2, "servo torque written"),
        Channel("torque_enabled", "1"),
        Channel("ramp", "1"),
        Channel("wki_ok", "1"),
        Channel("wki_c_xi", "1"),
        Channel("wki_d_a1_m", "m", 3),
        Channel("wki_d_a2_m", "m", 3),
        Channel("wki_xi_a1", "1", 4),
        Channel("vme_ok", "1"),
        Channel("controller_paused", "1"),
        Channel("trip", "1", 1, "1 on the cycle a safety trip happened"),
        Channel("p_hat_hand_mass_kg", "kg", 1, "IO-RAC estimate of the hand mass"),
        Channel("servo_goal_rad", "rad", 2, "servo_position mode: goal joint angles written (NaN otherwise)"),
        Channel("servo_current_a", "A", 2, "present servo current as measured (NaN when unknown or torque off)"),
        Channel("sim_rho_true_rad", "rad", 2, "simulation only: true wrist angles"),
        Channel("sim_rho_intended_rad", "rad", 2, "simulation only: the user's intended voluntary motion"),
        Channel("sim_u_tremor_nm", "N·m", 2, "simulation only: tremor torque"),
        Channel("sim_u_user_nm", "N·m", 2, "simulation only: the user's (PID) wrist torque"),
        Channel("sim_q_exo_rad", "rad", 6, "simulation only: true exoskeleton joint angles"),
        Channel("sim_constraint_residual", "1", 1, "simulation only: ‖ψ‖∞ of the attachment constraint"),
    )
)
