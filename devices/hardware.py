"""The real exoskeleton as the engine's devices (tawe_engine.io Protocols): the servo bus as the
:class:`ActuatorSink` and the sensor board plus the servos' feedback as the :class:`SensorSource`.

Lifecycle (house style): ``configure()`` opens the ports, checks the servo models, writes the
servo configuration with torque off and starts reading (INACTIVE: read only); ``activate()``
enables torque and arms the Bus Watchdog (ACTIVE); ``write`` is refused unless ACTIVE;
``deactivate()`` commands zero current and disables torque; ``close()`` also closes the ports.

Torque commands become Goal Current through the documented torque–current model
(devices/dxl/control_table.py: τ = k_t I), clipped to the configured current limit — which is
also written to the servos' Current Limit, so the servo enforces it a second time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from devices.dxl.bus import ALERT_BIT, BusConfig, ServoBus, ServoConfig
from devices.dxl.control_table import MODELS, OperatingMode
from devices.sensor_board import EncoderCalibration, SensorBoard
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, Lifecycle, SensorFrame

__all__ = ["DynamixelServos", "HardwareSensors"]

Array = NDArray[np.float64]


class DynamixelServos(Lifecycle):
    """Two XM430s. ``mode="current"``: ``write(torque_nm)`` (2,) N·m → Goal Current;
    ``mode="position"`` (current-based position, sec. 6.3.2): ``write_position(q_rad)`` (2,) →
    Goal Position, the servos' own loop acting within ``current_limit_a``."""

    def __init__(
        self,
        bus: ServoBus,
        *,
        mode: str = "current",
        current_limit_a: tuple[float, float] = (1.0, 1.0),
        watchdog_s: float = 0.1,
    ) -> None:
        super().__init__(f"servos {bus.config.port}")
        if mode not in ("current", "position"):
            raise DeviceFault(f"servo mode must be current or position, not {mode!r}")
        self.mode = mode
        self.bus = bus
        self.current_limit_a = np.asarray(current_limit_a, dtype=float)
        self.watchdog_s = watchdog_s
        self._amps = np.zeros(2)
        self._kt = np.ones(2)

    def configure(self) -> None:
        if not self.bus.is_open:
            self.bus.open()
        op = OperatingMode.CURRENT if self.mode == "current" else OperatingMode.CURRENT_BASED_POSITION
        self.bus.configure(ServoConfig(mode=op, current_limit_a=tuple(float(v) for v in self.current_limit_a)))
        self._kt[:] = [MODELS[self.bus.models[i]].torque_constant_nm_per_a for i in self.bus.config.ids]
        self._to(DeviceState.INACTIVE)

    def activate(self) -> None:
        if self.state is not DeviceState.INACTIVE:
            raise DeviceFault(f"{self.name}: activate from {self.state.value}")
        if self.mode == "current":
            self._amps[:] = 0.0
            self.bus.write_current(self._amps)
        else:
            self.bus.read_feedback()
            self.bus.write_position(self.bus.position_rad)  # torque on where the joints are
        self.bus.torque(True, watchdog_s=self.watchdog_s)
        self._to(DeviceState.ACTIVE)

    def deactivate(self) -> None:
        if self.state is DeviceState.ACTIVE:
            try:
                if self.mode == "current":
                    self._amps[:] = 0.0
                    self.bus.write_current(self._amps)
            finally:
                self.bus.torque(False)
        self._to(DeviceState.INACTIVE)

    def close(self) -> None:
        try:
            if self.state is DeviceState.ACTIVE:
                self.deactivate()
        finally:
            self.bus.close()
            self._to(DeviceState.UNCONFIGURED)

    def write(self, torque_nm: Array) -> None:
        self.require_active("torque write")
        if self.mode != "current":
            raise DeviceFault(f"{self.name}: in position mode, torque write refused")
        if not np.all(np.isfinite(torque_nm)):
            raise DeviceFault(f"{self.name}: a non-finite torque is refused")
        np.divide(torque_nm, self._kt, out=self._amps)
        np.clip(self._amps, -self.current_limit_a, self.current_limit_a, out=self._amps)
        self.bus.write_current(self._amps)

    def write_position(self, q_rad: Array) -> None:
        self.require_active("position write")
        if self.mode != "position":
            raise DeviceFault(f"{self.name}: in current mode, position write refused")
        if not np.all(np.isfinite(q_rad)):
            raise DeviceFault(f"{self.name}: a non-finite goal position is refused")
        self.bus.write_position(q_rad)


class HardwareSensors(Lifecycle):
    """The sensor board's frame plus the servos' present current and hardware error bits.

    One sync read of the feedback per call. Its status packets carry the alert bit: when a servo
    sets it, the Hardware Error Status is read in the same call for the cause, so a hardware
    error trips the engine in the cycle that first sees it (it costs no bus time until then). The
    Bus Watchdog's expiry sets no alert bit: the error status and the watchdog are also read every
    ``status_every`` calls (an expired watchdog means the host was silent for ≥ watchdog_s, which
    the stale-frame and overrun trips catch first). Temperature and voltage are for
    :meth:`ServoBus.read_status` outside the loop."""

    def __init__(self, board: SensorBoard, bus: ServoBus, *, status_every: int = 25, bus_miss_limit: int = 3) -> None:
        super().__init__("hardware sensors")
        self.board = board
        self.bus = bus
        self.status_every = status_every
        self.bus_miss_limit = bus_miss_limit
        self.bus_misses = 0  # consecutive cycles without servo feedback
        self._n = 0
        self._hw_error = 0

    def configure(self) -> None:
        self.board.configure()
        if not self.bus.is_open:
            self.bus.open()
        self._to(DeviceState.INACTIVE)

    def activate(self) -> None:
        self._to(DeviceState.ACTIVE)

    def deactivate(self) -> None:
        self._to(DeviceState.INACTIVE)

    def close(self) -> None:
        self.board.close()
        self._to(DeviceState.UNCONFIGURED)

    def read(self, frame: SensorFrame) -> bool:
        """The board's newest frame; the servo feedback may miss up to ``bus_miss_limit``
        consecutive cycles (current reported NaN: unknown) before it is a device fault."""
        new = self.board.read(frame)
        try:
            self.bus.read_feedback()
            if self.bus.alert or self._n % self.status_every == 0:
                self._hw_error = self.bus.read_hw_errors()
                if self.bus.alert and not self._hw_error:
                    self._hw_error = ALERT_BIT  # an alert whose cause did not read back still trips
            self.bus_misses = 0
            frame.servo_current_a[:] = self.bus.current_a
        except DeviceFault:
            self.bus_misses += 1
            frame.servo_current_a[:] = np.nan
            if self.bus_misses > self.bus_miss_limit:
                raise
        self._n += 1
        frame.hw_error = self._hw_error
        return new


def make_hardware(
    servo_port: str,
    board_port: str,
    *,
    calibration: EncoderCalibration | None = None,
    latency_ms: float = 1.0,
    servo_mode: str = "current",
    current_limit_a: tuple[float, float] = (1.0, 1.0),
    watchdog_s: float = 0.1,
) -> tuple[HardwareSensors, DynamixelServos]:
    """The pair of devices for the engine on real (or emulated) hardware."""
    bus = ServoBus(BusConfig(port=servo_port, latency_ms=latency_ms))
    board = SensorBoard(board_port, calibration or EncoderCalibration())
    servos = DynamixelServos(bus, mode=servo_mode, current_limit_a=current_limit_a, watchdog_s=watchdog_s)
    return HardwareSensors(board, bus), servos
