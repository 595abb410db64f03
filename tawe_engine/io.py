"""What the engine needs from the outside world, as small Protocols (DESIGN.md §2-3).

``devices/`` implements these (the simulated plant, the Dynamixel servos and sensor board,
their byte-level emulators); ``tawe_engine`` never imports ``devices``. Every device follows one
lifecycle (house style)::

    UNCONFIGURED --configure()--> INACTIVE (read only, torque off) --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE;   any --close()--> UNCONFIGURED

and refuses writes unless ACTIVE (:class:`Lifecycle` implements the bookkeeping once).

A sensor frame is preallocated by the engine and filled in place by the source:

    seq (int)            increments once per new board frame (staleness is judged on it)
    t_s (float)          the board's timestamp, s
    encoders_rad (6,)    exoskeleton joint angles q_exo, calibrated (zero offsets, directions)
    gyro_rad_s (3,)      IMU angular rate, IMU axes
    accel_m_s2 (3,)      IMU specific force, IMU axes
    servo_current_a (2,) present current of the two servos (NaN when the source has none)
    hw_error (int)       servo hardware-error bits (0 = none)
    valid (bool)         False when the frame failed its checks (CRC, range)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import DeviceFault

__all__ = [
    "ActuatorSink",
    "DeviceState",
    "Lifecycle",
    "SensorFrame",
    "SensorSource",
    "TelemetrySink",
]

Array = NDArray[np.float64]


class DeviceState(Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"


_ALLOWED = {
    (DeviceState.UNCONFIGURED, DeviceState.INACTIVE),
    (DeviceState.INACTIVE, DeviceState.ACTIVE),
    (DeviceState.ACTIVE, DeviceState.INACTIVE),
    (DeviceState.INACTIVE, DeviceState.UNCONFIGURED),
    (DeviceState.ACTIVE, DeviceState.UNCONFIGURED),
}


class Lifecycle:
    """The device state machine; subclasses call :meth:`_to` and :meth:`require_active`."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.state = DeviceState.UNCONFIGURED

    def _to(self, new: DeviceState) -> None:
        if new is self.state:
            return
        if (self.state, new) not in _ALLOWED:
            raise DeviceFault(f"{self.name}: cannot go from {self.state.value} to {new.value}")
        self.state = new

    def require_active(self, what: str) -> None:
        if self.state is not DeviceState.ACTIVE:
            raise DeviceFault(f"{self.name}: {what} refused while {self.state.value} (writes need the active state)")


@dataclass
class SensorFrame:
    """One sensor frame, filled in place (layout in the module docstring)."""

    seq: int = -1
    t_s: float = math.nan
    encoders_rad: Array = field(default_factory=lambda: np.zeros(6))
    gyro_rad_s: Array = field(default_factory=lambda: np.zeros(3))
    accel_m_s2: Array = field(default_factory=lambda: np.zeros(3))
    servo_current_a: Array = field(default_factory=lambda: np.full(2, np.nan))
    hw_error: int = 0
    valid: bool = False


class Device(Protocol):
    state: DeviceState

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...


class SensorSource(Device, Protocol):
    """Fills ``frame`` with the newest data; returns False when nothing new arrived."""

    def read(self, frame: SensorFrame) -> bool: ...


class ActuatorSink(Device, Protocol):
    """Servo commands — only while ACTIVE (torque enabled). A sink is configured for one kind:
    ``write`` (torque, N·m, (2,)) in current mode, ``write_position`` (goal joint angles of the
    actuated joints, rad, (2,)) in current-based position mode, where the servo's own position
    loop acts within its current limits (sec. 6.3.2). The other kind is refused (DeviceFault)."""

    def write(self, torque_nm: Array) -> None: ...
    def write_position(self, q_rad: Array) -> None: ...


class TelemetrySink(Protocol):
    """Receives one fixed-layout telemetry row (see :mod:`tawe_engine.telemetry`) per cycle."""

    def publish(self, row: Array) -> None: ...
