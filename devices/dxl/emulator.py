"""A byte-level XM430 emulator: Protocol 2.0 on the master side of a pty, for the subset the lab
uses — ping (also broadcast), read, write, sync read, sync write, reboot — with the control-table
behaviour the driver depends on (devices/dxl/control_table.py): EEPROM items writable only with
torque off, Goal Current bounded by Current Limit, position limits in position mode, the Bus
Watchdog, hardware errors that shut the servo down until a reboot, the alert bit.

Motion: without a coupling each servo is a simple geared motor (current mode: J q̈ = k_t I − b q̇;
position modes: a critically damped approach to the goal); a coupling (``Coupling``) replaces that
with another model — the simulated plant in hardware-mode tests.

Fault injection (``FaultCommand`` over a pipe, for tests and ``tawe devices selftest``): drop the
next N status packets, corrupt the next N (one flipped byte), delay the next N by S seconds,
raise a hardware error on a servo (overload, …), disconnect (close the pty: the cable pulled).

``wire_baud`` > 0 delays each status packet by its transmission time at that baud rate (10 bits
per byte), so timings include the wire as on a real bus.
"""

from __future__ import annotations

import math
import os
import select
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Protocol

from devices.dxl.control_table import (
    BAUD_RATES,
    CURRENT_UNIT_A,
    EEPROM_END,
    MODELS,
    POSITION_CENTRE,
    POSITION_KD_NMS_RAD,
    POSITION_KP_NM_RAD,
    POSITION_UNIT_RAD,
    TABLE_SIZE,
    VELOCITY_UNIT_RAD_S,
    WATCHDOG_UNIT_S,
    Item,
    OperatingMode,
)
from devices.dxl.protocol import BROADCAST_ID, Inst, Packet, PacketParser, StatusError, encode

__all__ = ["Coupling", "EmulatedServo", "FaultCommand", "ServoBusEmulator", "hold_reply", "serve"]

# read-only items: model number, firmware, Registered Instruction, Hardware Error Status, and
# everything from Realtime Tick (120) on (the present values)
READ_ONLY = {0, 1, 6, 69, 70, *range(120, TABLE_SIZE)}


class Coupling(Protocol):
    """Replaces the emulator's own motor model: called once per served packet with the time."""

    def exchange(self, t: float, servos: list[EmulatedServo]) -> None: ...


@dataclass
class EmulatedServo:
    """One XM430's control table and motion state."""

    dxl_id: int
    model_number: int = 1020
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    q_rad: float = 0.0  # horn angle relative to the centre position
    qd_rad_s: float = 0.0
    current_a: float = 0.0
    last_packet_t: float = 0.0
    watchdog_expired: bool = False
    inertia: float = 2e-4  # geared motor at the horn, kg·m² (free-running model only)
    damping: float = 0.05  # N·m·s/rad

    def __post_init__(self) -> None:
        self.reset_table()

    def reset_table(self) -> None:
        t = self.table
        t[:] = bytes(TABLE_SIZE)
        self.set(Item.MODEL_NUMBER, self.model_number)
        self.set(Item.FIRMWARE_VERSION, 48)
        self.set(Item.ID, self.dxl_id)
        self.set(Item.BAUD_RATE, 1)
        self.set(Item.RETURN_DELAY_TIME, 250)
        self.set(Item.OPERATING_MODE, int(OperatingMode.POSITION))
        self.set(Item.TEMPERATURE_LIMIT, 80)
        self.set(Item.CURRENT_LIMIT, MODELS[self.model_number].current_limit_max)
        self.set(Item.MAX_POSITION_LIMIT, 4095)
        self.set(Item.MIN_POSITION_LIMIT, 0)
        self.set(Item.SHUTDOWN, 0x34)  # overload, electrical shock, overheating (e-Manual default)
        self.set(Item.PRESENT_INPUT_VOLTAGE, 120)
        self.set(Item.PRESENT_TEMPERATURE, 33)
        self.set(Item.GOAL_POSITION, POSITION_CENTRE + round(self.q_rad / POSITION_UNIT_RAD))
        self.watchdog_expired = False

    def get(self, item: tuple[int, int], signed: bool = False) -> int:
        a, n = item
        return int.from_bytes(self.table[a : a + n], "little", signed=signed)

    def set(self, item: tuple[int, int], value: int) -> None:
        a, n = item
        self.table[a : a + n] = int(value).to_bytes(n, "little", signed=value < 0)

    @property
    def torque_on(self) -> bool:
        return self.table[Item.TORQUE_ENABLE[0]] == 1

    @property
    def hw_error(self) -> int:
        return self.table[Item.HARDWARE_ERROR_STATUS[0]]

    def raise_hw_error(self, bit: int) -> None:
        self.table[Item.HARDWARE_ERROR_STATUS[0]] |= 1 << bit
        if self.table[Item.SHUTDOWN[0]] & (1 << bit):
            self.table[Item.TORQUE_ENABLE[0]] = 0

    def write(self, addr: int, data: bytes) -> int:
        """Apply a write; returns a status error number (0 = accepted)."""
        end = addr + len(data)
        if addr < 0 or end > TABLE_SIZE or not data:
            return StatusError.DATA_LENGTH
        if any(a in READ_ONLY for a in range(addr, end)):
            return StatusError.ACCESS
        if addr < EEPROM_END and self.torque_on:
            return StatusError.ACCESS  # EEPROM is locked while torque is on (e-Manual §2.1)
        trial = bytearray(self.table)
        trial[addr:end] = data
        err = self._validate(trial, addr, end)
        if err:
            return err
        was_on = self.torque_on
        self.table[:] = trial
        if _overlaps(addr, end, Item.BUS_WATCHDOG) and self.get(Item.BUS_WATCHDOG) == 0:
            self.watchdog_expired = False
        if self.torque_on and not was_on:
            # torque on: the goal position starts at the present one (no jump)
            self.set(Item.GOAL_POSITION, POSITION_CENTRE + round(self.q_rad / POSITION_UNIT_RAD))
        return 0

    def _validate(self, trial: bytearray, addr: int, end: int) -> int:
        def val(item: tuple[int, int], signed: bool = False) -> int:
            a, n = item
            return int.from_bytes(trial[a : a + n], "little", signed=signed)

        if _overlaps(addr, end, Item.TORQUE_ENABLE) and val(Item.TORQUE_ENABLE) not in (0, 1):
            return StatusError.DATA_RANGE
        if _overlaps(addr, end, Item.TORQUE_ENABLE) and val(Item.TORQUE_ENABLE) == 1 and self.hw_error:
            return StatusError.RESULT_FAIL  # shut down: only a reboot restores torque
        if _overlaps(addr, end, Item.OPERATING_MODE) and val(Item.OPERATING_MODE) not in (0, 1, 3, 4, 5, 16):
            return StatusError.DATA_RANGE
        if _overlaps(addr, end, Item.BAUD_RATE) and val(Item.BAUD_RATE) not in BAUD_RATES:
            return StatusError.DATA_RANGE
        if _overlaps(addr, end, Item.CURRENT_LIMIT) and val(Item.CURRENT_LIMIT) > MODELS[self.model_number].current_limit_max:
            return StatusError.DATA_RANGE
        if _overlaps(addr, end, Item.BUS_WATCHDOG) and val(Item.BUS_WATCHDOG) > 127:
            return StatusError.DATA_RANGE
        goal_written = _overlaps(addr, end, Item.GOAL_CURRENT) or _overlaps(addr, end, Item.GOAL_POSITION)
        if goal_written and self.watchdog_expired:
            return StatusError.DATA_RANGE  # e-Manual §2.4.22: goals refused until the watchdog is cleared
        if _overlaps(addr, end, Item.GOAL_CURRENT) and abs(val(Item.GOAL_CURRENT, True)) > val(Item.CURRENT_LIMIT):
            return StatusError.DATA_LIMIT
        if _overlaps(addr, end, Item.GOAL_POSITION) and val(Item.OPERATING_MODE) == OperatingMode.POSITION:
            g = val(Item.GOAL_POSITION, True)
            if not val(Item.MIN_POSITION_LIMIT) <= g <= val(Item.MAX_POSITION_LIMIT):
                return StatusError.DATA_LIMIT
        return 0

    def command_current(self) -> float:
        """The motor current (A) the servo drives now from its table and state (q_rad, qd_rad_s):
        Goal Current in current mode, its own current-limited PD in the position modes, zero with
        torque off or an expired watchdog (current mode)."""
        if not self.torque_on:
            self.current_a = 0.0
            return 0.0
        mode = self.get(Item.OPERATING_MODE)
        limit = self.get(Item.CURRENT_LIMIT) * CURRENT_UNIT_A
        if mode == OperatingMode.CURRENT:
            i = 0.0 if self.watchdog_expired else self.get(Item.GOAL_CURRENT, True) * CURRENT_UNIT_A
        else:
            kt = MODELS[self.model_number].torque_constant_nm_per_a
            goal = (self.get(Item.GOAL_POSITION, True) - POSITION_CENTRE) * POSITION_UNIT_RAD
            i = (POSITION_KP_NM_RAD * (goal - self.q_rad) - POSITION_KD_NMS_RAD * self.qd_rad_s) / kt
        self.current_a = max(-limit, min(limit, i))
        return self.current_a

    def step_motion(self, dt: float) -> None:
        """The free-running motor model over dt (when no coupling drives the servo)."""
        if dt <= 0:
            return
        kt = MODELS[self.model_number].torque_constant_nm_per_a
        n = max(1, math.ceil(dt / 2e-4))
        h = dt / n
        for _ in range(n):
            acc = (kt * self.command_current() - self.damping * self.qd_rad_s) / self.inertia
            self.qd_rad_s += h * acc
            self.q_rad += h * self.qd_rad_s

    def publish_present(self) -> None:
        self.set(Item.PRESENT_POSITION, POSITION_CENTRE + round(self.q_rad / POSITION_UNIT_RAD))
        self.set(Item.PRESENT_VELOCITY, round(self.qd_rad_s / VELOCITY_UNIT_RAD_S))
        self.set(Item.PRESENT_CURRENT, round(self.current_a / CURRENT_UNIT_A))

    def check_watchdog(self, t: float) -> None:
        wd = self.get(Item.BUS_WATCHDOG)
        if self.torque_on and 0 < wd <= 127 and t - self.last_packet_t > wd * WATCHDOG_UNIT_S:
            self.watchdog_expired = True
            self.table[Item.BUS_WATCHDOG[0]] = 0xFF  # reads back as −1
            self.set(Item.GOAL_CURRENT, 0)
            self.set(Item.GOAL_POSITION, POSITION_CENTRE + round(self.q_rad / POSITION_UNIT_RAD))
            self.qd_rad_s = 0.0  # the servo stops


def _overlaps(a: int, b: int, item: tuple[int, int]) -> bool:
    return a < item[0] + item[1] and item[0] < b


@dataclass
class FaultCommand:
    """kind: drop | corrupt | delay | hw_error | disconnect; count packets; delay_s; servo id; bit."""

    kind: str
    count: int = 1
    delay_s: float = 0.0
    dxl_id: int = 1
    bit: int = 5


class ServoBusEmulator:
    """Several servos on one bus; ``handle(packet, t)`` returns the status bytes to send."""

    def __init__(self, servos: list[EmulatedServo], *, coupling: Coupling | None = None, wire_baud: float = 0.0) -> None:
        self.servos = {s.dxl_id: s for s in servos}
        self.coupling = coupling
        self.wire_baud = wire_baud
        self.t_motion = time.monotonic()
        self.drop = 0
        self.corrupt = 0
        self.delay_n = 0
        self.delay_s = 0.0
        self.packets = 0

    def apply(self, cmd: FaultCommand) -> None:
        if cmd.kind == "drop":
            self.drop += cmd.count
        elif cmd.kind == "corrupt":
            self.corrupt += cmd.count
        elif cmd.kind == "delay":
            self.delay_n, self.delay_s = cmd.count, cmd.delay_s
        elif cmd.kind == "hw_error":
            self.servos[cmd.dxl_id].raise_hw_error(cmd.bit)
        else:
            raise ValueError(f"unknown fault {cmd.kind!r}")

    def advance(self, t: float) -> None:
        dt = t - self.t_motion
        self.t_motion = t
        for s in self.servos.values():
            s.check_watchdog(t)
        if self.coupling is not None:
            self.coupling.exchange(t, list(self.servos.values()))
        else:
            for s in self.servos.values():
                s.step_motion(dt)
        for s in self.servos.values():
            s.publish_present()

    def _status(self, s: EmulatedServo, params: bytes = b"", err: int = 0) -> bytes:
        alert = StatusError.ALERT if s.hw_error else 0
        return encode(s.dxl_id, Inst.STATUS, params, error=err | alert)

    def handle(self, p: Packet, t: float) -> list[bytes]:
        self.packets += 1
        targets = list(self.servos.values()) if p.dxl_id == BROADCAST_ID else [s for s in [self.servos.get(p.dxl_id)] if s]
        ids = (
            p.params[4:]
            if p.inst == Inst.SYNC_READ
            else p.params[4 :: 1 + (p.params[2] | p.params[3] << 8)]
            if p.inst == Inst.SYNC_WRITE and len(p.params) >= 4
            else b""
        )
        for s in targets + [self.servos[i] for i in ids if i in self.servos]:
            s.last_packet_t = t  # before the watchdog check: a packet that waited in the buffer while this
            # emulator was descheduled still counts as the host talking (a real servo never stalls)
        self.advance(t)
        out: list[bytes] = []
        if p.inst == Inst.PING:
            for s in sorted(targets, key=lambda s: s.dxl_id):
                out.append(self._status(s, struct.pack("<HB", s.model_number, s.table[Item.FIRMWARE_VERSION[0]])))
        elif p.inst == Inst.READ and p.dxl_id != BROADCAST_ID and targets and len(p.params) == 4:
            s = targets[0]
            addr, n = struct.unpack("<HH", p.params)
            if addr + n > TABLE_SIZE or n == 0:
                out.append(self._status(s, err=StatusError.DATA_LENGTH))
            else:
                out.append(self._status(s, bytes(s.table[addr : addr + n])))
        elif p.inst == Inst.WRITE and p.dxl_id != BROADCAST_ID and targets and len(p.params) >= 3:
            s = targets[0]
            addr = p.params[0] | p.params[1] << 8
            out.append(self._status(s, err=s.write(addr, p.params[2:])))
        elif p.inst == Inst.REBOOT and targets and p.dxl_id != BROADCAST_ID:
            s = targets[0]
            out.append(self._status(s))
            q, qd = s.q_rad, s.qd_rad_s
            keep = bytes(s.table[:EEPROM_END])
            s.reset_table()
            s.table[:EEPROM_END] = keep  # EEPROM survives a reboot; RAM and errors do not
            s.q_rad, s.qd_rad_s = q, qd
        elif p.inst == Inst.SYNC_READ and p.dxl_id == BROADCAST_ID and len(p.params) >= 5:
            addr, n = struct.unpack("<HH", p.params[:4])
            for i in p.params[4:]:
                sr = self.servos.get(i)
                if sr is None:
                    continue
                sr.last_packet_t = t
                ok = addr + n <= TABLE_SIZE and n > 0
                out.append(
                    self._status(sr, bytes(sr.table[addr : addr + n]) if ok else b"", 0 if ok else StatusError.DATA_LENGTH)
                )
        elif p.inst == Inst.SYNC_WRITE and p.dxl_id == BROADCAST_ID and len(p.params) >= 4:
            addr, n = struct.unpack("<HH", p.params[:4])
            body = p.params[4:]
            if n > 0 and len(body) % (n + 1) == 0:
                for k in range(0, len(body), n + 1):
                    sw = self.servos.get(body[k])
                    if sw is not None:
                        sw.last_packet_t = t
                        sw.write(addr, body[k + 1 : k + 1 + n])  # no status for sync write
        elif p.dxl_id != BROADCAST_ID and targets:
            out.append(self._status(targets[0], err=StatusError.INSTRUCTION))
        return self._faults(out)

    def _faults(self, out: list[bytes]) -> list[bytes]:
        res = []
        for pkt in out:
            if self.drop:
                self.drop -= 1
                continue
            if self.corrupt:
                self.corrupt -= 1
                b = bytearray(pkt)
                b[len(b) // 2] ^= 0x5A
                pkt = bytes(b)
            res.append(pkt)
        return res

    def response_delay(self, out: list[bytes]) -> float:
        """Return delay + wire time of the response (s); an injected delay on top."""
        d = 0.0
        if out:
            s = next(iter(self.servos.values()))
            d += s.get(Item.RETURN_DELAY_TIME) * 2e-6
            if self.wire_baud > 0:
                d += sum(len(o) for o in out) * 10.0 / self.wire_baud
            if self.delay_n:
                self.delay_n -= 1
                d += self.delay_s
        return d


def serve(
    master_fd: int,
    bus: ServoBusEmulator,
    control: Connection | None = None,
    *,
    stop: Callable[[], bool] | None = None,
    spin: bool = False,
    trace: list[tuple[int, float, float, float]] | None = None,
) -> dict[str, Any]:
    """Serve the bus on a pty master until ``control`` sends "stop"/"disconnect", the pipe
    closes, or ``stop()`` is true. Returns counters. ``spin`` polls without sleeping (a real
    servo answers within microseconds; a sleeping emulator adds the OS's wake-up latency).
    ``trace`` collects (instruction, woke, parsed, replied) monotonic times per answered packet."""
    parser = PacketParser()
    fds: list[Any] = [master_fd] + ([control] if control is not None else [])
    wait = 0.0 if spin else 0.005
    try:
        while stop is None or not stop():
            r, _, _ = select.select(fds, [], [], wait)
            now = time.monotonic()
            if control is not None and control in r:
                try:
                    msg = control.recv()
                except EOFError:
                    break
                if msg == "stop":
                    break
                if isinstance(msg, FaultCommand):
                    if msg.kind == "disconnect":
                        break
                    bus.apply(msg)
                    control.send("ok")
                continue
            if master_fd in r:
                try:
                    data = os.read(master_fd, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    break
                for pkt in parser.feed(data):
                    t_rx = time.monotonic()
                    out = bus.handle(pkt, t_rx)
                    if out:
                        d = bus.response_delay(out)
                        if d > 0:
                            hold_reply(d, spin)
                        os.write(master_fd, b"".join(out))
                        if trace is not None:
                            trace.append((pkt.inst, now, t_rx, time.monotonic()))
            else:
                bus.advance(now)  # the watchdog runs while the bus is quiet
    finally:
        os.close(master_fd)
    return {"packets": bus.packets, "crc_errors": parser.crc_errors}


def hold_reply(d: float, spin: bool) -> None:
    """Hold the reply for d seconds: short waits (the wire time) spin, since sleep() overshoots
    them by its timer slack; long ones (injected delays) sleep unless ``spin``."""
    if not spin and d > 0.002:
        time.sleep(d)
        return
    end = time.perf_counter() + d
    while time.perf_counter() < end:
        pass
