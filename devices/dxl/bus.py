"""The servo bus: two (or more) XM430s on a U2D2 through dynamixel-sdk, Protocol 2.0.

Timing. The stock ``PortHandler`` reads with ``timeout=0`` and busy-polls until its packet
timeout, which is 2 × the FTDI latency timer (16 ms assumed) + 2 ms ≈ 34 ms. A reader that
spins holds its core, and the bytes it waits for reach the tty through a kernel worker thread
(the tty flip buffer, for a pty as for a USB serial adapter) that may have been woken on that
very core: on a loaded 2-core machine the reply then waits for the spin to end.
:class:`LowLatencyPort` blocks in ``select`` until the bytes arrive or the packet deadline
passes (measured, docs/hardware.md: spinning for the first 2 ms of each reply, as it did
before, raised the loaded p99 from 0.8 ms to 2.8 ms and lost cycles, for 40 µs gained at p50
on an idle machine); the clock is monotonic; the packet timeout is the wire time +
2 × ``latency_ms`` (the latency timer we require, 1 ms) + a margin, not 34 ms.

Every transaction is retried up to ``retries`` times on a missing or corrupt status packet (the
set-up — model check and configuration, before any run — for at least ``setup_patience_s``, so a
host stall cannot fail it), and failures raise :class:`DeviceFault` with the SDK's message and the servo. On Linux the USB serial
latency timer is checked (``/sys/bus/usb-serial/devices/ttyUSBn/latency_timer``): above 1 ms a
warning says how to lower it.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from dynamixel_sdk import (  # type: ignore[import-untyped]
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PortHandler,
)
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler  # type: ignore[import-untyped]
from numpy.typing import NDArray

from devices.dxl.control_table import (
    CURRENT_UNIT_A,
    FEEDBACK_LEN,
    FEEDBACK_START,
    MODELS,
    POSITION_CENTRE,
    POSITION_UNIT_RAD,
    VELOCITY_UNIT_RAD_S,
    VOLTAGE_UNIT_V,
    WATCHDOG_UNIT_S,
    Item,
    OperatingMode,
    decode_hw_error,
    to_signed,
)
from tawe_engine.errors import DeviceFault

__all__ = ["ALERT_BIT", "WATCHDOG_EXPIRED_BIT", "BusConfig", "LowLatencyPort", "ServoBus", "ServoConfig", "latency_timer_ms"]

Array = NDArray[np.float64]


class LowLatencyPort(PortHandler):  # type: ignore[misc]
    """PortHandler with blocking reads to a deadline and a short, monotonic packet timeout."""

    def __init__(self, port_name: str, *, latency_ms: float = 1.0, margin_ms: float = 1.0) -> None:
        super().__init__(port_name)
        self.latency_ms = latency_ms
        self.margin_ms = margin_ms

    def getCurrentTime(self) -> float:  # the SDK names
        return time.monotonic() * 1000.0

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + self.margin_ms

    def readPort(self, length: int) -> bytes:
        fd = self.ser.fileno()
        deadline = self.packet_start_time + self.packet_timeout
        buf = b""
        while len(buf) < length:
            rem = (deadline - self.getCurrentTime()) / 1000.0
            if not select.select([fd], [], [], max(rem, 0.0))[0]:
                break
            try:
                chunk = os.read(fd, length - len(buf))
            except OSError as err:
                self.is_using = False  # the SDK would otherwise refuse every later transaction as "in use"
                raise DeviceFault(f"servo bus {self.port_name}: read failed ({err.strerror}); cable unplugged?") from None
            if not chunk:
                self.is_using = False
                raise DeviceFault(f"servo bus {self.port_name}: the port closed (cable unplugged?)")
            buf += chunk
        return buf

    def clearPort(self) -> None:
        try:
            self.ser.reset_input_buffer()
        except Exception as err:  # termios.error, OSError
            self.is_using = False
            raise DeviceFault(f"servo bus {self.port_name}: the port failed ({err}); cable unplugged?") from None

    def writePort(self, packet: list[int]) -> int:
        try:
            return int(self.ser.write(bytes(packet)))
        except OSError as err:
            self.is_using = False
            raise DeviceFault(f"servo bus {self.port_name}: write failed ({err.strerror}); cable unplugged?") from None


_ID, _LEN_L, _LEN_H, _INST, _ERR, _P0 = 4, 5, 6, 7, 8, 8
WATCHDOG_EXPIRED_BIT = 1 << 8  # beyond the servo's own 8 error bits (reported by read_hw_errors)
ALERT_BIT = 1 << 9  # a status packet's alert bit with no cause read back (fail closed: still a hardware error)
STATUS_ALERT = 0x80  # Protocol 2.0 status packet, Error field bit 7: a hardware error is latched


class CheckedPacketHandler(Protocol2PacketHandler):  # type: ignore[misc]
    """The SDK's Protocol 2.0 handler, except that a status packet from the right ID but of the
    wrong length is discarded: after a timed-out request its late reply may arrive during the
    next transaction, and the SDK matches replies on the ID only — a late 10-byte feedback
    packet was read as a 1-byte Hardware Error Status (bits 6: a false trip). A late reply of
    the same shape can still pass; :meth:`ServoBus.read_feedback` clears the port on failure.
    ``rx_error`` keeps each servo's Error field of its last sync-read status (the SDK drops it)."""

    def __init__(self) -> None:
        super().__init__()
        self.rx_error: dict[int, int] = {}

    @staticmethod
    def _status_len(tx: list[int]) -> int | None:
        inst = tx[_INST]
        if inst == 0x02:  # READ: error + data + crc + inst
            return (tx[_P0 + 2] | tx[_P0 + 3] << 8) + 4
        if inst == 0x01:  # PING: model (2) + firmware (1)
            return 7
        if inst in (0x03, 0x08):  # WRITE, REBOOT: no data
            return 4
        return None

    def txRxPacket(self, port: Any, txpacket: list[int]) -> tuple[Any, int, int]:  # the SDK's name
        want = self._status_len(txpacket)
        result = self.txPacket(port, txpacket)
        if result != COMM_SUCCESS:
            return None, result, 0
        if txpacket[_ID] == 0xFE:
            port.is_using = False
            return None, result, 0
        port.setPacketTimeout((want or 4) + 7)
        while True:
            rx, result = self.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return rx, result, 0
            if rx[_ID] == txpacket[_ID] and (want is None or (rx[_LEN_L] | rx[_LEN_H] << 8) == want):
                return rx, result, rx[_ERR]

    def readRx(self, port: Any, dxl_id: int, length: int) -> tuple[list[int], int, int]:  # the SDK's name
        while True:
            rx, result = self.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return [], result, 0
            if rx[_ID] == dxl_id and (rx[_LEN_L] | rx[_LEN_H] << 8) == length + 4:
                # GroupSyncRead drops the Error field: keep it, for the alert bit
                self.rx_error[dxl_id] = rx[_ERR]
                return list(rx[_P0 + 1 : _P0 + 1 + length]), result, rx[_ERR]


def latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer of a USB serial port (ms), None when not a USB serial device."""
    dev = os.path.basename(os.path.realpath(port))
    p = Path("/sys/bus/usb-serial/devices") / dev / "latency_timer"
    try:
        return int(p.read_text().strip())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class ServoConfig:
    """What ``configure`` writes (torque off) and verifies by reading back."""

    mode: OperatingMode = OperatingMode.CURRENT
    current_limit_a: float | tuple[float, ...] = 1.0  # one for all servos, or one per servo
    min_position_rad: float | None = None  # position mode only (relative to the centre)
    max_position_rad: float | None = None
    watchdog_s: float = 0.1  # Bus Watchdog; 0 = off

    def __post_init__(self) -> None:
        lims = self.current_limit_a if isinstance(self.current_limit_a, tuple) else (self.current_limit_a,)
        if not all(0 < v <= 1193 * CURRENT_UNIT_A for v in lims):
            raise DeviceFault(f"current_limit_a must be in (0, {1193 * CURRENT_UNIT_A:.2f}] A")

    def limit_for(self, k: int) -> float:
        c = self.current_limit_a
        return float(c[k] if isinstance(c, tuple) else c)
        if not (self.watchdog_s == 0 or WATCHDOG_UNIT_S <= self.watchdog_s <= 127 * WATCHDOG_UNIT_S):
            raise DeviceFault("watchdog_s must be 0 (off) or 0.02…2.54 s")


@dataclass(frozen=True)
class BusConfig:
    port: str
    ids: tuple[int, ...] = (1, 2)
    baud: int = 1_000_000
    retries: int = 5  # configuration and status transactions (not in the cycle: riding out a stall is fine)
    # set-up (model check, configure) keeps retrying for at least this long: before a run, a host
    # stall of 10-100 ms (a loaded machine) must not fail it; torque on/off and status reads,
    # which can happen from the cycle, keep the count above alone
    setup_patience_s: float = 0.5
    feedback_retries: int = 1  # the per-cycle sync read: one retry fits the cycle, more would not
    latency_ms: float = 1.0
    models: tuple[int, ...] = tuple(MODELS)  # accepted model numbers
    low_latency: bool = True  # False: the SDK's stock PortHandler (for comparison in the self-test)


@dataclass
class BusStats:
    transactions: int = 0
    retries: int = 0
    failures: int = 0
    warnings: list[str] = field(default_factory=list)


class ServoBus:
    """Open, scan, configure, torque, sync read feedback / sync write goals, status, reboot."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self.port = LowLatencyPort(config.port, latency_ms=config.latency_ms) if config.low_latency else PortHandler(config.port)
        self.ph = CheckedPacketHandler()
        self.stats = BusStats()
        self._patience_s = 0.0  # see _setting_up
        self.models: dict[int, int] = {}
        n = len(config.ids)
        self.position_rad = np.zeros(n)
        self.velocity_rad_s = np.zeros(n)
        self.current_a = np.zeros(n)
        self.alert = False  # a servo's last feedback status had the alert bit: a hardware error is latched
        self._read = GroupSyncRead(self.port, self.ph, FEEDBACK_START, FEEDBACK_LEN)
        for i in config.ids:
            self._read.addParam(i)
        # Hardware Error Status (70) through Bus Watchdog (98) in one sync read: both are needed
        # at the status rate, and an expired watchdog is silent otherwise (sync writes get no reply)
        self._hw_span = Item.BUS_WATCHDOG[0] - Item.HARDWARE_ERROR_STATUS[0] + 1
        self._read_hw = GroupSyncRead(self.port, self.ph, Item.HARDWARE_ERROR_STATUS[0], self._hw_span)
        for i in config.ids:
            self._read_hw.addParam(i)
        self._write_current = GroupSyncWrite(self.port, self.ph, *Item.GOAL_CURRENT)
        self._write_position = GroupSyncWrite(self.port, self.ph, *Item.GOAL_POSITION)
        for i in config.ids:
            self._write_current.addParam(i, [0, 0])
            self._write_position.addParam(i, [0, 0, 0, 0])
        self.is_open = False

    # ------------------------------------------------------------------ port
    def open(self) -> None:
        c = self.config
        try:
            ok = self.port.openPort() and self.port.setBaudRate(c.baud)
        except Exception as err:  # pyserial raises SerialException/OSError
            raise DeviceFault(f"servo bus: cannot open {c.port}: {err}") from None
        if not ok:
            raise DeviceFault(f"servo bus: cannot open {c.port} at {c.baud} baud")
        self.is_open = True
        lat = latency_timer_ms(c.port)
        if lat is not None and lat > 1:
            self.stats.warnings.append(
                f"{c.port}: USB latency timer is {lat} ms (> 1 ms adds up to {2 * lat} ms per transaction);"
                f" lower it: echo 1 | sudo tee /sys/bus/usb-serial/devices/{os.path.basename(os.path.realpath(c.port))}/latency_timer"
            )

    def close(self) -> None:
        if self.is_open:
            self.port.closePort()
            self.is_open = False

    # ------------------------------------------------------------------ transactions
    def _retry(self, what: str, dxl_id: int, fn: object) -> tuple[object, int]:
        last = ""
        attempt = 0
        until = time.monotonic() + self._patience_s
        while attempt <= self.config.retries or time.monotonic() < until:
            self.stats.transactions += 1
            if attempt:
                self.stats.retries += 1
                time.sleep(0.002 * min(attempt, 5))  # back off: a late reply lands in the buffer, not in the next try
                self.port.clearPort()
            attempt += 1
            *val, res, err = fn()  # type: ignore[operator]
            if res == COMM_SUCCESS:
                if err & 0x7F:
                    self.stats.failures += 1
                    raise DeviceFault(f"servo {dxl_id}: {what} refused: {self.ph.getRxPacketError(err)}")
                return (val[0] if val else None), err
            last = self.ph.getTxRxResult(res)
        self.stats.failures += 1
        raise DeviceFault(f"servo {dxl_id}: {what} failed after {attempt} tries: {last}")

    def ping(self, dxl_id: int) -> int:
        model, _ = self._retry("ping", dxl_id, lambda: self.ph.ping(self.port, dxl_id))
        return int(model)  # type: ignore[call-overload,no-any-return]

    def scan(self) -> dict[int, int]:
        """Broadcast ping: {id: model number} of every servo on the bus."""
        found, res = self.ph.broadcastPing(self.port)
        if res != COMM_SUCCESS and not found:
            return {}
        return {int(i): int(v[0]) for i, v in found.items()}

    def read(self, dxl_id: int, item: tuple[int, int], signed: bool = False) -> int:
        a, n = item
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[n]
        v, _ = self._retry(f"read of address {a}", dxl_id, lambda: fn(self.port, dxl_id, a))
        return to_signed(int(v), n) if signed else int(v)  # type: ignore[call-overload]

    def write(self, dxl_id: int, item: tuple[int, int], value: int) -> None:
        a, n = item
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[n]
        raw = value & ((1 << (8 * n)) - 1)
        self._retry(f"write of {value} to address {a}", dxl_id, lambda: fn(self.port, dxl_id, a, raw))

    @contextmanager
    def _setting_up(self) -> Iterator[None]:
        """Transactions of the set-up, retried for ``BusConfig.setup_patience_s`` at least."""
        before, self._patience_s = self._patience_s, self.config.setup_patience_s
        try:
            yield
        finally:
            self._patience_s = before

    def check_models(self) -> dict[int, int]:
        """Ping every configured servo and refuse unknown models."""
        with self._setting_up():
            return self._check_models()

    def _check_models(self) -> dict[int, int]:
        for i in self.config.ids:
            m = self.ping(i)
            if m not in self.config.models:
                raise DeviceFault(
                    f"servo {i}: model number {m} is not an XM430 ({', '.join(MODELS[k].name for k in self.config.models)})"
                )
            self.models[i] = m
        return dict(self.models)

    def configure(self, cfg: ServoConfig) -> None:
        """Torque off, then return delay 0, mode, current limit, position limits, watchdog; read back."""
        with self._setting_up():
            self._configure(cfg)

    def _configure(self, cfg: ServoConfig) -> None:
        self._check_models()
        for k, i in enumerate(self.config.ids):
            self.write(i, Item.TORQUE_ENABLE, 0)
            self.write(i, Item.BUS_WATCHDOG, 0)  # also clears an expired watchdog
            want = {
                Item.RETURN_DELAY_TIME: 0,
                Item.OPERATING_MODE: int(cfg.mode),
                Item.CURRENT_LIMIT: round(cfg.limit_for(k) / CURRENT_UNIT_A),
            }
            if cfg.min_position_rad is not None:
                want[Item.MIN_POSITION_LIMIT] = POSITION_CENTRE + round(cfg.min_position_rad / POSITION_UNIT_RAD)
            if cfg.max_position_rad is not None:
                want[Item.MAX_POSITION_LIMIT] = POSITION_CENTRE + round(cfg.max_position_rad / POSITION_UNIT_RAD)
            for item, v in want.items():
                self.write(i, item, v)
                back = self.read(i, item)
                if back != v:
                    raise DeviceFault(f"servo {i}: address {item[0]} reads back {back}, wrote {v}")
        self.config_written = cfg

    def torque(self, on: bool, watchdog_s: float = 0.0) -> None:
        """Torque on (then the Bus Watchdog, so the servos stop if the host stops) or off."""
        for i in self.config.ids:
            if on:
                self.write(i, Item.TORQUE_ENABLE, 1)
                if watchdog_s > 0:
                    self.write(i, Item.BUS_WATCHDOG, max(1, round(watchdog_s / WATCHDOG_UNIT_S)))
            else:
                self.write(i, Item.BUS_WATCHDOG, 0)
                self.write(i, Item.TORQUE_ENABLE, 0)

    def read_feedback(self) -> None:
        """One sync read of present current, velocity and position of every servo (one retry)."""
        last = ""
        for attempt in range(self.config.feedback_retries + 1):
            self.stats.transactions += 1
            if attempt:
                self.stats.retries += 1
                self.port.clearPort()
            self.ph.rx_error.clear()
            res = self._read.txRxPacket()
            if res == COMM_SUCCESS:
                self.alert = any(self.ph.rx_error.get(i, 0) & STATUS_ALERT for i in self.config.ids)
                for k, i in enumerate(self.config.ids):
                    d = self._read.data_dict[i]
                    if len(d) != FEEDBACK_LEN:
                        break
                    self.current_a[k] = to_signed(d[0] | d[1] << 8, 2) * CURRENT_UNIT_A
                    self.velocity_rad_s[k] = to_signed(int.from_bytes(bytes(d[2:6]), "little"), 4) * VELOCITY_UNIT_RAD_S
                    self.position_rad[k] = (
                        int.from_bytes(bytes(d[6:10]), "little", signed=True) - POSITION_CENTRE
                    ) * POSITION_UNIT_RAD
                else:
                    return
            last = self.ph.getTxRxResult(res)
        self.stats.failures += 1
        self.port.clearPort()
        raise DeviceFault(f"servo bus: sync read of the feedback failed: {last or 'short status'}")

    def write_current(self, amps: Array) -> None:
        """Sync write of Goal Current (A), clipped to the configured limit by the caller."""
        for k, i in enumerate(self.config.ids):
            v = round(float(amps[k]) / CURRENT_UNIT_A) & 0xFFFF
            self._write_current.changeParam(i, [v & 0xFF, v >> 8])
        self._tx(self._write_current)

    def write_position(self, rad: Array) -> None:
        """Sync write of Goal Position (rad from the centre)."""
        for k, i in enumerate(self.config.ids):
            v = (POSITION_CENTRE + round(float(rad[k]) / POSITION_UNIT_RAD)) & 0xFFFFFFFF
            self._write_position.changeParam(i, list(v.to_bytes(4, "little")))
        self._tx(self._write_position)

    def _tx(self, g: GroupSyncWrite) -> None:
        self.stats.transactions += 1
        res = g.txPacket()
        if res != COMM_SUCCESS:
            self.stats.failures += 1
            raise DeviceFault(f"servo bus: sync write failed: {self.ph.getTxRxResult(res)}")

    def read_hw_errors(self) -> int:
        """OR of every servo's Hardware Error Status, plus ``WATCHDOG_EXPIRED_BIT`` when a servo's
        Bus Watchdog has expired (it then refuses goals: the host lost contact too long), in one
        sync read (cheap enough for the cycle at the status rate)."""
        self.stats.transactions += 1
        res = self._read_hw.txRxPacket()
        if res != COMM_SUCCESS:
            self.stats.failures += 1
            self.port.clearPort()
            raise DeviceFault(f"servo bus: sync read of the hardware error status failed: {self.ph.getTxRxResult(res)}")
        bits = 0
        for i in self.config.ids:
            d = self._read_hw.data_dict[i]
            if len(d) != self._hw_span:
                raise DeviceFault(f"servo {i}: short status in the hardware error read")
            bits |= d[0]
            if d[-1] == 0xFF:
                bits |= WATCHDOG_EXPIRED_BIT
        return bits

    def read_status(self) -> dict[int, dict[str, object]]:
        """Hardware error bits (decoded), temperature and input voltage of every servo."""
        out: dict[int, dict[str, object]] = {}
        for i in self.config.ids:
            hw = self.read(i, Item.HARDWARE_ERROR_STATUS)
            out[i] = {
                "hw_error": hw,
                "hw_errors": decode_hw_error(hw),
                "temperature_c": self.read(i, Item.PRESENT_TEMPERATURE),
                "input_voltage_v": self.read(i, Item.PRESENT_INPUT_VOLTAGE) * VOLTAGE_UNIT_V,
            }
        return out

    def reboot(self, dxl_id: int) -> None:
        """Reboot one servo (clears its hardware error; torque comes back off)."""
        self._retry("reboot", dxl_id, lambda: self.ph.reboot(self.port, dxl_id))
        time.sleep(0.05)
