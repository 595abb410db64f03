"""The servo bus driver (devices.dxl.bus, dynamixel-sdk) against the XM430 emulator in another
process on a pty; and the engine-facing devices (devices.hardware) lifecycle."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS

from devices.dxl.bus import WATCHDOG_EXPIRED_BIT, BusConfig, ServoBus, ServoConfig
from devices.dxl.control_table import CURRENT_UNIT_A, MODELS, Item, OperatingMode
from devices.dxl.emulator import EmulatedServo, FaultCommand
from devices.emulate import Emulator, emulated_servos
from devices.hardware import DynamixelServos, HardwareSensors
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, SensorFrame

pytestmark = pytest.mark.realtime  # the bus against the emulator in another process, on the wall clock


@pytest.fixture()
def emu() -> Iterator[Emulator]:
    with emulated_servos(wire_baud=0.0) as e:
        yield e


@pytest.fixture()
def bus(emu: Emulator) -> Iterator[ServoBus]:
    # ≈ 11 ms timeouts and more retries: this VM stalls for up to ~100 ms now and then, which is
    # not what these tests are about (the timing is `tawe devices selftest`'s business)
    b = ServoBus(BusConfig(port=emu.path, latency_ms=5.0, retries=5, feedback_retries=5))
    b.open()
    yield b
    b.close()


def test_scan_finds_both_servos_and_the_model_is_checked(bus: ServoBus, emu: Emulator) -> None:
    assert bus.scan() == {1: 1020, 2: 1020}
    assert bus.check_models() == {1: 1020, 2: 1020}
    strict = ServoBus(BusConfig(port=emu.path, models=(1030,)))
    strict.open()
    with pytest.raises(DeviceFault, match="not an XM430"):
        strict.check_models()
    strict.close()


def test_configuration_is_written_and_read_back_and_eeprom_is_locked_under_torque(bus: ServoBus) -> None:
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=0.5))
    assert bus.read(1, Item.OPERATING_MODE) == 0
    assert bus.read(2, Item.RETURN_DELAY_TIME) == 0
    assert bus.read(1, Item.CURRENT_LIMIT) == round(0.5 / CURRENT_UNIT_A)
    bus.torque(True)
    with pytest.raises(DeviceFault, match=r"servo 1: write .* refused"):
        bus.write(1, Item.OPERATING_MODE, 3)  # EEPROM while torque is on
    with pytest.raises(DeviceFault, match="refused"):
        bus.write(1, Item.GOAL_CURRENT, round(0.6 / CURRENT_UNIT_A))  # above the Current Limit
    bus.torque(False)


def _feedback(bus: ServoBus) -> None:
    """read_feedback, tolerating this VM's occasional 100 ms stalls (the motion is under test)."""
    for _ in range(5):
        try:
            bus.read_feedback()
            return
        except DeviceFault:
            time.sleep(0.05)
    bus.read_feedback()


def test_sync_write_and_sync_read_move_the_servos(bus: ServoBus) -> None:
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=1.0))
    bus.torque(True)
    for _ in range(50):
        bus.write_current(np.array([0.2, -0.1]))
        _feedback(bus)
        time.sleep(0.004)
    np.testing.assert_allclose(bus.current_a, [0.2, -0.1], atol=CURRENT_UNIT_A)
    assert bus.velocity_rad_s[0] > 0.1 > -0.1 > bus.velocity_rad_s[1]  # the free motors spin up
    assert bus.position_rad[0] > 0 > bus.position_rad[1]
    bus.configure(ServoConfig(mode=OperatingMode.POSITION, current_limit_a=1.0))
    bus.torque(True)
    for _ in range(150):
        bus.write_position(np.array([0.5, -0.3]))
        _feedback(bus)
        time.sleep(0.004)
    np.testing.assert_allclose(bus.position_rad, [0.5, -0.3], atol=0.02)


def test_lost_corrupt_and_late_status_packets_are_retried_then_reported(bus: ServoBus, emu: Emulator) -> None:
    bus.check_models()
    for cmd in (FaultCommand("drop", 1), FaultCommand("corrupt", 1)):
        r0 = bus.stats.retries
        emu.fault(cmd)
        bus.read_feedback()
        assert bus.stats.retries >= r0 + 1
    emu.fault(FaultCommand("drop", 12))  # both replies of all six attempts
    with pytest.raises(DeviceFault, match="sync read of the feedback failed"):
        bus.read_feedback()
    time.sleep(0.05)
    bus.port.clearPort()
    emu.fault(FaultCommand("drop", 0))
    emu.fault(FaultCommand("drop", 0))


def test_the_set_up_rides_out_a_stall_that_outlasts_the_retry_count(emu: Emulator) -> None:
    """Ten dropped status packets (a host or bus stall) outlast six tries: in the set-up, which
    keeps trying for setup_patience_s, the model check goes through; a plain read, which keeps
    the count alone, reports the failure."""
    b = ServoBus(BusConfig(port=emu.path, retries=5, setup_patience_s=2.0))
    b.open()
    try:
        emu.fault(FaultCommand("drop", 10))
        assert b.check_models() == {1: 1020, 2: 1020} and b.stats.retries >= 10
        emu.fault(FaultCommand("drop", 10))
        with pytest.raises(DeviceFault, match="failed after 6 tries"):
            b.read(1, Item.PRESENT_TEMPERATURE)
    finally:
        b.close()


def test_hardware_errors_shut_the_servo_down_until_a_reboot(bus: ServoBus, emu: Emulator) -> None:
    bus.configure(ServoConfig())
    bus.torque(True)
    emu.fault(FaultCommand("hw_error", dxl_id=1, bit=5))
    st = bus.read_status()
    assert st[1]["hw_errors"] == ["overload error"] and st[2]["hw_error"] == 0
    assert bus.read(1, Item.TORQUE_ENABLE) == 0  # Shutdown (63) includes overload by default
    with pytest.raises(DeviceFault, match="refused"):
        bus.write(1, Item.TORQUE_ENABLE, 1)
    bus.reboot(1)
    assert bus.read_status()[1]["hw_error"] == 0
    bus.write(1, Item.TORQUE_ENABLE, 1)


def test_the_bus_watchdog_stops_the_servos_when_the_host_stops_writing(bus: ServoBus) -> None:
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=1.0))
    bus.torque(True, watchdog_s=0.06)
    bus.write_current(np.array([0.3, 0.3]))
    time.sleep(0.2)  # the host goes silent
    bus.read_feedback()
    assert bus.read(1, Item.BUS_WATCHDOG) == 255
    assert bus.read_hw_errors() & WATCHDOG_EXPIRED_BIT  # reported with the error bits: the engine trips
    assert abs(bus.current_a[0]) < CURRENT_UNIT_A and abs(bus.velocity_rad_s[0]) < 0.05  # stopped
    with pytest.raises(DeviceFault, match="refused"):
        bus.write(1, Item.GOAL_CURRENT, 10)
    bus.write(1, Item.BUS_WATCHDOG, 0)  # clearing it makes goals writable again
    bus.write(1, Item.GOAL_CURRENT, 10)


def test_pulling_the_cable_is_a_clear_device_fault(bus: ServoBus, emu: Emulator) -> None:
    bus.check_models()
    emu.fault(FaultCommand("disconnect"))
    time.sleep(0.05)
    with pytest.raises(DeviceFault, match="cable"):
        for _ in range(3):
            bus.read_feedback()


def test_the_actuator_refuses_writes_unless_active_and_maps_torque_to_current(emu: Emulator) -> None:
    servos = DynamixelServos(ServoBus(BusConfig(port=emu.path)), current_limit_a=(0.5, 0.5))
    with pytest.raises(DeviceFault, match="refused while unconfigured"):
        servos.write(np.array([0.1, 0.1]))
    servos.configure()
    assert servos.state is DeviceState.INACTIVE
    assert servos.bus.read(1, Item.TORQUE_ENABLE) == 0
    with pytest.raises(DeviceFault, match="refused while inactive"):
        servos.write(np.array([0.1, 0.1]))
    servos.activate()
    kt = MODELS[1020].torque_constant_nm_per_a
    servos.write(np.array([0.178, -5.0]))  # the second beyond the limit: clipped to 0.5 A
    servos.bus.read_feedback()
    np.testing.assert_allclose(servos.bus.current_a, [0.178 / kt, -0.5], atol=CURRENT_UNIT_A)
    servos.deactivate()
    assert servos.bus.read(2, Item.TORQUE_ENABLE) == 0
    servos.close()
    assert servos.state is DeviceState.UNCONFIGURED


def test_emulated_servo_rejects_out_of_range_values() -> None:
    s = EmulatedServo(1)
    assert s.write(Item.OPERATING_MODE[0], bytes([2])) != 0  # not a mode the XM430 has
    assert s.write(Item.MODEL_NUMBER[0], b"\x00\x00") != 0  # read only
    assert s.write(Item.BUS_WATCHDOG[0], bytes([200])) != 0
    assert s.write(Item.OPERATING_MODE[0], bytes([5])) == 0


def test_the_hardware_error_bits_of_all_servos_come_in_one_sync_read(bus: ServoBus, emu: Emulator) -> None:
    bus.check_models()
    assert bus.read_hw_errors() == 0
    emu.fault(FaultCommand("hw_error", dxl_id=2, bit=2))
    n = bus.stats.transactions
    assert bus.read_hw_errors() == 0b100
    assert bus.stats.transactions == n + 1


def test_a_late_reply_of_another_shape_is_not_taken_for_the_answer(bus: ServoBus, emu: Emulator) -> None:
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=1.0))
    bus.torque(True)
    bus.write_current(np.array([0.1, 0.1]))  # present current 37 units: the feedback's first byte
    bus.read_feedback()
    emu.fault(FaultCommand("delay", 1, delay_s=0.05))  # the next reply (the 10-byte feedback) comes late
    assert bus._read.txRxPacket() != COMM_SUCCESS  # timed out after ≈ 11 ms
    time.sleep(0.035)  # the emulator is still holding the late reply: ask just before it comes
    # the late feedback (ID 1, 10 bytes) arrives while address 70 (1 byte) is read: it must be skipped
    assert bus.read(1, Item.HARDWARE_ERROR_STATUS) == 0


class _QuietBoard:
    """A sensor board that always has a new frame (the servo side is under test)."""

    def configure(self) -> None: ...

    def close(self) -> None: ...

    def read(self, frame: SensorFrame) -> bool:
        return True


def test_a_hardware_error_reaches_the_frame_in_the_cycle_its_alert_bit_arrives(bus: ServoBus, emu: Emulator) -> None:
    """The alert bit of the feedback's status packets is read every cycle; the cause (Hardware
    Error Status) is read in that same cycle, not at the next every-25th status read."""
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=0.5))
    hw = HardwareSensors(_QuietBoard(), bus, status_every=25)  # type: ignore[arg-type]
    hw.configure()
    f = SensorFrame()
    for _ in range(3):  # the first call is a scheduled status read; the next two are not
        hw.read(f)
        assert f.hw_error == 0 and not bus.alert
    emu.fault(FaultCommand("hw_error", dxl_id=2, bit=5))
    hw.read(f)  # call 4 of 25: only the alert bit can have told it
    assert bus.alert and f.hw_error == 1 << 5
