"""The safety supervisor (DESIGN.md §6): the last stage before the actuators.

Every cycle, :meth:`SafetySupervisor.check` looks for *trips* — conditions after which nothing
may move until an operator clears them — and :meth:`SafetySupervisor.limit` shapes the command
that is allowed through. Trips (each an :class:`Event` with time, cause and values):

    rom_hard          a wrist angle outside the hard range of motion      (torque off this cycle)
    velocity          |ẏ| above velocity_max_rad_s
    current_limit     a measured servo current above current_max_a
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
they trip and the output is zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ConfigError

__all__ = ["HARD_TORQUE_CEILING_NM", "Event", "SafetyLimits", "SafetySupervisor"]

Array = NDArray[np.float64]
HARD_TORQUE_CEILING_NM = 2.0  # sec. 2.1.2: the servos' usable torque in TAWE; limits may only lower it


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
    """Per-subject limits (SI). ROM pairs are (lower, upper) per DOF [wfe, rud], rad."""

    torque_max_nm: float = HARD_TORQUE_CEILING_NM
    current_max_a: float = 2.0
    rom_soft_rad: tuple[tuple[float, float], tuple[float, float]] = (
        (math.radians(-70.0), math.radians(70.0)),
        (math.radians(-35.0), math.radians(25.0)),
    )
    rom_hard_rad: tuple[tuple[float, float], tuple[float, float]] = (
        (math.radians(-85.0), math.radians(85.0)),
        (math.radians(-45.0), math.radians(30.0)),
    )
    velocity_max_rad_s: float = 10.0
    stale_frame_cycles: int = 3
    corrupt_frame_cycles: int = 3
    heartbeat_timeout_s: float = 0.1
    overrun_limit: int = 5
    ramp_s: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 < self.torque_max_nm <= HARD_TORQUE_CEILING_NM):
            raise ConfigError(f"must be in (0, {HARD_TORQUE_CEILING_NM}] N·m", field="safety.torque_max_nm")
        for name in ("current_max_a", "velocity_max_rad_s", "heartbeat_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError("must be a positive finite number", field=f"safety.{name}")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0.0):
            raise ConfigError("must be ≥ 0", field="safety.ramp_s")
        for name in ("stale_frame_cycles", "corrupt_frame_cycles", "overrun_limit"):
            if getattr(self, name) < 1:
                raise ConfigError("must be ≥ 1", field=f"safety.{name}")
        for j, ((slo, shi), (hlo, hhi)) in enumerate(zip(self.rom_soft_rad, self.rom_hard_rad)):
            if not (hlo < slo < shi < hhi):
                raise ConfigError(f"DOF {j}: need hard_lower < soft_lower < soft_upper < hard_upper", field="safety.rom_soft_rad")

    def is_at_most_as_permissive_as(self, other: SafetyLimits) -> list[str]:
        """Names of the limits that ``self`` relaxes relative to ``other`` (empty: only tighter)."""
        looser = []
        for f in ("torque_max_nm", "current_max_a", "velocity_max_rad_s", "heartbeat_timeout_s"):
            if getattr(self, f) > getattr(other, f):
                looser.append(f)
        for f in ("stale_frame_cycles", "corrupt_frame_cycles", "overrun_limit"):
            if getattr(self, f) > getattr(other, f):
                looser.append(f)
        for f in ("rom_soft_rad", "rom_hard_rad"):
            for (a_lo, a_hi), (b_lo, b_hi) in zip(getattr(self, f), getattr(other, f)):
                if a_lo < b_lo or a_hi > b_hi:
                    looser.append(f)
                    break
        return looser

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SafetySupervisor:
    """Counts and checks; holds no engine state except its watchdog counters."""

    def __init__(self, limits: SafetyLimits | None = None, n_q: int = 2) -> None:
        self.limits = limits or SafetyLimits()
        self.n_q = n_q
        self.stale_count = 0
        self.corrupt_count = 0
        self.saturations = 0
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

    def check_frame(self, new: bool, valid: bool) -> tuple[str, dict[str, float | str]] | None:
        """Frame watchdogs (run every cycle, whatever the engine state)."""
        L = self.limits
        self.stale_count = 0 if new else self.stale_count + 1
        if new:
            self.corrupt_count = 0 if valid else self.corrupt_count + 1
        if self.stale_count >= L.stale_frame_cycles:
            return "stale_frame", {"cycles_without_frame": float(self.stale_count)}
        if self.corrupt_count >= L.corrupt_frame_cycles:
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
    ) -> tuple[str, dict[str, float | str]] | None:
        """The trips that need the state estimate; returns (cause, values) or None."""
        L = self.limits
        if hw_error:
            return "hardware_error", {"bits": float(hw_error)}
        if heartbeat_age_s > L.heartbeat_timeout_s:
            return "heartbeat", {"age_s": heartbeat_age_s}
        if overrun_streak >= L.overrun_limit:
            return "deadline_overrun", {"misses_in_a_row": float(overrun_streak)}
        h = self._hard
        for j in range(self.n_q):
            if not (h[j, 0] <= y[j] <= h[j, 1]):
                return "rom_hard", {"dof": float(j), "y_rad": float(y[j]), "lower": float(h[j, 0]), "upper": float(h[j, 1])}
            if abs(y_dot[j]) > L.velocity_max_rad_s:
                return "velocity", {"dof": float(j), "y_dot_rad_s": float(y_dot[j])}
        for i in range(current_a.shape[0]):
            c = float(current_a[i])
            if c == c and abs(c) > L.current_max_a:  # NaN: the source reports no current
                return "current_limit", {"motor": float(i), "current_a": c}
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
        if ramp < 1.0:
            out *= max(ramp, 0.0)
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
