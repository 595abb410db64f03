"""The safety supervisor (DESIGN.md §6): the last stage before the actuators.

Every cycle, :meth:`SafetySupervisor.check` looks for *trips* — conditions after which nothing
may move until an operator clears them — and :meth:`SafetySupervisor.limit` shapes the command
that is allowed through. Trips (each an :class:`Event` with time, cause and values):

    rom_hard          a wrist angle outside the hard range of motion      (torque off this cycle)
    velocity          |ẏ| above velocity_max_rad_s
    current_limit     a measured servo current above current_max_a
    current_unknown   no servo current reading for stale_frame_cycles cycles with torque on
    torque_limit      a measured servo torque |I| k_t above torque_max_nm + 10 % (servo-position mode's ceiling)
    stale_frame       no new sensor frame for stale_frame_cycles cycles
    corrupt_frame     corrupt_frame_cycles invalid frames in a row
    hardware_error    the servos report hardware-error bits
    heartbeat         no heartbeat from the server for heartbeat_timeout_s
    deadline_overrun  overrun_limit missed deadlines in a row
    nonfinite         NaN/Inf at any stage (the stage is named)
    estop             the operator's e-stop

Shaping (not trips), in order: soft range of motion — a wrist output y beyond its soft limit
gets the component of u_y that pushes it further out removed (in y space, u_y = J_uᵀ u_exo,
mapped back by the minimum-norm inverse); ramp — output × s(t), s rising 0 → 1 over ramp_s
after start (½ − ½cos, C¹); torque ceiling — if any |u_i| > torque_max_nm the whole vector is
scaled down (direction kept), so |u_i| ≤ torque_max_nm always. Non-finite commands never pass:
they trip and the output is zero. Every check fails closed: a NaN compared with a limit trips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError
from tawe_engine.schema import check_fields, param, relaxed_fields

__all__ = [
    "HARD_TORQUE_CEILING_NM",
    "ROM_CEILING_RAD",
    "TAWE_SERVO_TORQUE_CONSTANTS_NM_A",
    "XM430_CURRENT_CEILING_A",
    "XM430_VELOCITY_CEILING_RAD_S",
    "XM430_W350_TORQUE_CONSTANT_NM_A",
    "Event",
    "SafetyLimits",
    "SafetySupervisor",
    "effective_current_limit_a",
]

Array = NDArray[np.float64]

# Hardware ceilings: constants no limit can exceed, in any actuation mode (DESIGN.md §6).
HARD_TORQUE_CEILING_NM = 2.0  # sec. 2.1.2: the servos' usable torque in TAWE; limits may only lower it
XM430_CURRENT_CEILING_A = 1193 * 2.69e-3  # the XM430's Current Limit (38) range: 1193 units of 2.69 mA = 3.21 A
XM430_VELOCITY_CEILING_RAD_S = 1023 * 0.229 * 2.0 * math.pi / 60.0  # Velocity Limit (44) range: 1023 × 0.229 rev/min = 24.5 rad/s
XM430_W350_TORQUE_CONSTANT_NM_A = 4.1 / 2.3  # stall 4.1 N·m at 2.3 A, 12 V (e-Manual): the linear torque–current model
TAWE_SERVO_TORQUE_CONSTANTS_NM_A = (XM430_W350_TORQUE_CONSTANT_NM_A, XM430_W350_TORQUE_CONSTANT_NM_A)  # TAWE's two W350s
# The exoskeleton's workspace (Fig. 2.8, DESIGN.md §5): WFE −85…85°, RUD −45…30°, [[lo, hi] WFE, [lo, hi] RUD]. The design
# is verified well-conditioned inside it only, so no hard range of motion may reach beyond it.
ROM_CEILING_RAD = ((math.radians(-85.0), math.radians(85.0)), (math.radians(-45.0), math.radians(30.0)))
# Measured torque (|I| k_t) may exceed torque_max_nm by this fraction before it trips: the servo's own current loop
# settles at its limit with ripple, and the linear k_t model is good to about this (devices/dxl/control_table.py).
MEASURED_TORQUE_MARGIN = 0.1


def effective_current_limit_a(
    current_limit_a: tuple[float, ...], torque_max_nm: float, torque_constant_nm_a: tuple[float, ...]
) -> tuple[float, ...]:
    """The Current Limit to give each servo: the configured one, bounded so that the servo's own
    loop can never make more than ``torque_max_nm`` (|I| k_t ≤ τ_max) nor exceed the XM430's
    range — in every actuation mode (in servo-position mode the servos' loop, not the engine,
    sets the force)."""
    if len(current_limit_a) != len(torque_constant_nm_a):
        raise ConfigError("one current limit per servo", field="servos.current_limit_a")
    out = []
    for i, k in zip(current_limit_a, torque_constant_nm_a):
        if not (math.isfinite(i) and i > 0.0 and math.isfinite(k) and k > 0.0):
            raise ConfigError("current limits and torque constants must be positive", field="servos.current_limit_a")
        out.append(min(i, torque_max_nm / k, XM430_CURRENT_CEILING_A))
    return tuple(out)


@dataclass(frozen=True)
class Event:
    """Something that happened in the engine: a trip, a command, a parameter change, a marker."""

    t_s: float
    kind: str
    cause: str
    values: dict[str, float | str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {"t_s": self.t_s, "kind": self.kind, "cause": self.cause, "values": dict(self.values)}


@dataclass(frozen=True)
class SafetyLimits:
    """Per-subject limits (SI), each declared once with its unit, bounds and direction of
    safety (:mod:`tawe_engine.schema`). ROM pairs are (lower, upper) per DOF [wfe, rud], rad.
    While torque is enabled a change may only tighten each field (``tighter``)."""

    torque_max_nm: float = param(
        HARD_TORQUE_CEILING_NM, unit="N·m", lo=0.0, lo_open=True, hi=HARD_TORQUE_CEILING_NM, tighter="lower",
        doc="per-motor torque ceiling: the command is scaled down to it; measured torque above it (+10 %) trips",
        eq="sec. 2.1.2",
    )  # fmt: skip
    current_max_a: float = param(
        2.0, unit="A", lo=0.0, lo_open=True, hi=XM430_CURRENT_CEILING_A, tighter="lower",
        doc="a measured servo current above this trips (current_limit); at most the XM430's 3.21 A",
    )  # fmt: skip
    rom_soft_rad: tuple[tuple[float, float], tuple[float, float]] = param(
        ((math.radians(-70.0), math.radians(70.0)), (math.radians(-35.0), math.radians(25.0))),
        unit="rad", shape=(2, 2), tighter="inside", lo=ROM_CEILING_RAD[0][0], hi=ROM_CEILING_RAD[0][1],
        doc="soft range of motion [[lo, hi] WFE, [lo, hi] RUD]: output pushing further out is removed",
    )  # fmt: skip
    rom_hard_rad: tuple[tuple[float, float], tuple[float, float]] = param(
        ROM_CEILING_RAD,
        unit="rad", shape=(2, 2), tighter="inside", lo=ROM_CEILING_RAD[0][0], hi=ROM_CEILING_RAD[0][1],
        doc="hard range of motion [[lo, hi] WFE, [lo, hi] RUD]: outside it torque goes off; within the workspace"
        " WFE ±85°, RUD −45…30° (Fig. 2.8)",
    )  # fmt: skip
    velocity_max_rad_s: float = param(
        10.0, unit="rad/s", lo=0.0, lo_open=True, hi=XM430_VELOCITY_CEILING_RAD_S, tighter="lower",
        doc="a wrist angular speed |ẏ| above this trips; at most the XM430's Velocity Limit range, 24.5 rad/s",
    )  # fmt: skip
    stale_frame_cycles: int = param(
        3, unit="cycles", kind="int", lo=1, hi=25, tighter="lower",
        doc="cycles without a new sensor frame that trip the engine (3 = 12 ms at 250 Hz)",
    )  # fmt: skip
    corrupt_frame_cycles: int = param(
        3, unit="cycles", kind="int", lo=1, hi=25, tighter="lower",
        doc="consecutive invalid sensor frames (CRC, range, device read errors) that trip the engine",
    )  # fmt: skip
    heartbeat_timeout_s: float = param(
        0.1, unit="s", lo=0.0, lo_open=True, hi=1.0, tighter="lower",
        doc="no heartbeat from the service for this long trips the engine",
    )  # fmt: skip
    overrun_limit: int = param(
        5, unit="cycles", kind="int", lo=1, hi=50, tighter="lower",
        doc="missed deadlines in a row that trip the engine (5 = 20 ms without a cycle on time)",
    )  # fmt: skip
    ramp_s: float = param(
        1.0, unit="s", lo=0.0, hi=30.0, tighter="higher",
        doc="the output ramps in over this time after start (½ − ½cos); while armed it may only lengthen",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_fields(self, "safety")
        for j, ((slo, shi), (hlo, hhi)) in enumerate(zip(self.rom_soft_rad, self.rom_hard_rad)):
            clo, chi = ROM_CEILING_RAD[j]
            dof = ("WFE", "RUD")[j]
            if not (clo <= hlo and hhi <= chi):
                raise ConfigError(
                    f"DOF {j} ({dof}): must lie within the workspace {math.degrees(clo):.0f}°…{math.degrees(chi):.0f}°",
                    field=f"safety.rom_hard_rad[{j}]",
                )
            if not (hlo < slo < shi < hhi):
                raise ConfigError(
                    f"DOF {j} ({dof}): need hard_lower < soft_lower < soft_upper < hard_upper", field=f"safety.rom_soft_rad[{j}]"
                )

    def relaxed_fields(self, other: SafetyLimits) -> list[str]:
        """Names of the limits that ``self`` relaxes relative to ``other``, field by field
        (empty: only tighter). NaN anywhere counts as relaxed."""
        return relaxed_fields(self, other)

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SafetySupervisor:
    """Counts and checks; holds no engine state except its watchdog counters.

    Fail closed: every comparison is written so that NaN trips (``not (x <= limit)``). A servo
    current that is NaN means "no reading this cycle" (a missed bus read, torque off); with
    torque on, ``stale_frame_cycles`` such cycles in a row trip ``current_unknown``.
    ``torque_constant_nm_a`` (n_u,) turns a measured current into a torque: above
    ``torque_max_nm`` × (1 + 10 %) it trips ``torque_limit`` — in servo-position mode, where the
    servos' own loop sets the force, this is what holds the torque ceiling."""

    def __init__(
        self,
        limits: SafetyLimits | None = None,
        n_q: int = 2,
        torque_constant_nm_a: tuple[float, ...] = TAWE_SERVO_TORQUE_CONSTANTS_NM_A,
    ) -> None:
        self.limits = limits or SafetyLimits()
        self.n_q = n_q
        self.stale_count = 0
        self.corrupt_count = 0
        self.unknown_current_count = 0
        self.saturations = 0
        self._kt = tuple(float(k) for k in torque_constant_nm_a)
        if not all(math.isfinite(k) and k > 0.0 for k in self._kt):
            raise ConfigError("must be positive", field="pipeline.servo_torque_constant_nm_a")
        self._u_y = np.zeros(n_q)
        self._soft = np.array(self.limits.rom_soft_rad)
        self._hard = np.array(self.limits.rom_hard_rad)

    def set_limits(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self._soft = np.array(limits.rom_soft_rad)
        self._hard = np.array(limits.rom_hard_rad)

    def reset_watchdogs(self) -> None:
        self.stale_count = 0
        self.corrupt_count = 0
        self.unknown_current_count = 0

    def check_frame(self, new: bool, valid: bool) -> tuple[str, dict[str, float | str]] | None:
        """Frame watchdogs (run every cycle, whatever the engine state)."""
        L = self.limits
        self.stale_count = 0 if new else self.stale_count + 1
        if new:
            self.corrupt_count = 0 if valid else self.corrupt_count + 1
        if not self.stale_count < L.stale_frame_cycles:
            return "stale_frame", {"cycles_without_frame": float(self.stale_count)}
        if not self.corrupt_count < L.corrupt_frame_cycles:
            return "corrupt_frame", {"invalid_frames_in_a_row": float(self.corrupt_count)}
        return None

    def check(
        self,
        y: Array,
        y_dot: Array,
        current_a: Array,
        hw_error: int,
        heartbeat_age_s: float,
        overrun_streak: int,
        torque_enabled: bool = True,
    ) -> tuple[str, dict[str, float | str]] | None:
        """The trips that need the state estimate; returns (cause, values) or None."""
        L = self.limits
        if hw_error:
            return "hardware_error", {"bits": float(hw_error)}
        if not heartbeat_age_s <= L.heartbeat_timeout_s:  # NaN trips
            return "heartbeat", {"age_s": heartbeat_age_s}
        if not overrun_streak < L.overrun_limit:
            return "deadline_overrun", {"misses_in_a_row": float(overrun_streak)}
        h = self._hard
        for j in range(self.n_q):
            if not (h[j, 0] <= y[j] <= h[j, 1]):
                return "rom_hard", {"dof": float(j), "y_rad": float(y[j]), "lower": float(h[j, 0]), "upper": float(h[j, 1])}
            if not abs(y_dot[j]) <= L.velocity_max_rad_s:
                return "velocity", {"dof": float(j), "y_dot_rad_s": float(y_dot[j])}
        unknown = False
        tau_trip = L.torque_max_nm * (1.0 + MEASURED_TORQUE_MARGIN)
        for i in range(current_a.shape[0]):
            c = float(current_a[i])
            if c != c:  # NaN: no reading this cycle
                unknown = True
                continue
            if not abs(c) <= L.current_max_a:
                return "current_limit", {"motor": float(i), "current_a": c}
            if i < len(self._kt) and not abs(c) * self._kt[i] <= tau_trip:
                return "torque_limit", {"motor": float(i), "current_a": c, "torque_nm": abs(c) * self._kt[i]}
        self.unknown_current_count = self.unknown_current_count + 1 if (unknown and torque_enabled) else 0
        if not self.unknown_current_count < L.stale_frame_cycles:
            return "current_unknown", {"cycles_without_reading": float(self.unknown_current_count)}
        return None

    def limit(self, u_exo: Array, J_u: Array, y: Array, ramp: float, out: Array) -> bool:
        """Shape u_exo (n_u,) into ``out``: soft ROM, ramp, torque ceiling. J_u (n_u, n_q) maps
        ρ̇ to servo rates (u_y = J_uᵀ u_exo). Returns False (and zeros) if u_exo is not finite."""
        if not math.isfinite(float(u_exo.sum())):  # NaN/Inf anywhere
            out[:] = 0.0
            return False
        out[:] = u_exo
        s = self._soft
        u_y = self._u_y
        clipped = False
        for j in range(self.n_q):
            if y[j] > s[j, 1] or y[j] < s[j, 0]:
                if not clipped:
                    u_y[:] = J_u.T @ out
                    clipped = True
                if (y[j] > s[j, 1] and u_y[j] > 0.0) or (y[j] < s[j, 0] and u_y[j] < 0.0):
                    u_y[j] = 0.0
        if clipped:
            out[:] = np.linalg.pinv(J_u.T) @ u_y
            if not math.isfinite(float(out.sum())):
                out[:] = 0.0
        if not ramp >= 1.0:  # NaN: no output
            out *= ramp if ramp > 0.0 else 0.0
        m = float(np.max(np.abs(out)))
        if m > self.limits.torque_max_nm:
            out *= self.limits.torque_max_nm / m
            np.clip(out, -self.limits.torque_max_nm, self.limits.torque_max_nm, out=out)  # rounding
            self.saturations += 1
        return True

    def ramp_factor(self, t_since_start: float) -> float:
        r = self.limits.ramp_s
        if r <= 0.0 or t_since_start >= r:
            return 1.0
        if t_since_start <= 0.0:
            return 0.0
        return 0.5 - 0.5 * math.cos(math.pi * t_since_start / r)
