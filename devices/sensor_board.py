"""The Teensy sensor board: six 12-bit absolute encoders and an IMU (accelerometer + gyroscope)
streamed over USB serial at 250 Hz in a fixed binary frame (docs/hardware.md has the layout for
the firmware).

Frame, 40 bytes, little-endian::

    off size field
    0   2    sync            0xA5 0x5A
    2   1    version         1
    3   1    length          34 (bytes from seq through reserved)
    4   4    seq             uint32, +1 per frame (wraps)
    8   4    t_us            uint32, board clock in µs (wraps)
    12  12   encoder[6]      uint16 raw counts 0…4095 (bits 12-15 zero)
    24  6    accel[3]        int16, ACCEL_LSB_PER_G = 4096 (±8 g), IMU axes
    30  6    gyro[3]         int16, GYRO_LSB_PER_DPS = 16.4 (±2000 °/s), IMU axes
    36  1    status          bit 0 IMU ok, bit 1 encoder magnet ok (all six), bits 2-7 zero
    37  1    reserved        0
    38  2    crc             CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over bytes 2…37

The parser resynchronizes after garbage (searching the sync word), rejects frames whose version,
length, CRC or reserved bits are wrong, and counts dropped frames from gaps in ``seq``. Encoder
calibration (per-joint zero offsets in counts and directions ±1) belongs to the device and is
stored with it as JSON (:class:`EncoderCalibration`).
"""

from __future__ import annotations

import json
import math
import os
import select
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from devices.crc import Crc16
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, Lifecycle, SensorFrame

__all__ = [
    "ACCEL_LSB_PER_G",
    "FRAME_SIZE",
    "GYRO_LSB_PER_DPS",
    "BoardFrame",
    "EncoderCalibration",
    "FrameParser",
    "SensorBoard",
    "crc16_ccitt",
    "encode_frame",
]

Array = NDArray[np.float64]
SYNC = b"\xa5\x5a"
VERSION = 1
PAYLOAD = 34
FRAME_SIZE = 40
ACCEL_LSB_PER_G = 4096.0
GYRO_LSB_PER_DPS = 16.4
G0 = 9.80665
_BODY = struct.Struct("<BBII6H3h3hBB")  # version .. reserved (36 bytes)


_CRC = Crc16(0x1021, 0xFFFF)


def crc16_ccitt(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR."""
    return _CRC(data)


@dataclass(frozen=True)
class BoardFrame:
    """One decoded frame in raw units (counts, LSB)."""

    seq: int
    t_us: int
    encoders: tuple[int, ...]
    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    status: int


def encode_frame(f: BoardFrame) -> bytes:
    """The frame's 40 bytes (the firmware's job; here for the emulator and the tests)."""
    body = _BODY.pack(VERSION, PAYLOAD, f.seq & 0xFFFFFFFF, f.t_us & 0xFFFFFFFF, *f.encoders, *f.accel, *f.gyro, f.status, 0)
    c = crc16_ccitt(body)
    return SYNC + body + struct.pack("<H", c)


class FrameParser:
    """``feed(bytes)`` yields every valid frame; counters: ``frames``, ``dropped`` (seq gaps),
    ``crc_errors``, ``bad_header`` (wrong version/length/reserved), ``skipped`` (garbage bytes)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.frames = 0
        self.dropped = 0
        self.crc_errors = 0
        self.bad_header = 0
        self.skipped = 0
        self.last_seq: int | None = None

    def feed(self, data: bytes) -> Iterator[BoardFrame]:
        buf = self.buf
        buf.extend(data)
        while True:
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.skipped += len(buf) - keep
                del buf[: len(buf) - keep]
                return
            if i:
                self.skipped += i
                del buf[:i]
            if len(buf) < FRAME_SIZE:
                return
            frame = bytes(buf[:FRAME_SIZE])
            if frame[2] != VERSION or frame[3] != PAYLOAD or frame[37] != 0:
                self.bad_header += 1
                del buf[:1]
                continue
            if crc16_ccitt(frame[2:38]) != struct.unpack_from("<H", frame, 38)[0]:
                self.crc_errors += 1
                del buf[:1]
                continue
            v = _BODY.unpack_from(frame, 2)
            enc = v[4:10]
            if any(e > 4095 for e in enc) or v[16] & 0xFC:
                self.bad_header += 1
                del buf[:1]
                continue
            del buf[:FRAME_SIZE]
            seq = v[2]
            if self.last_seq is not None:
                gap = (seq - self.last_seq) & 0xFFFFFFFF
                if gap == 0 or gap > 0x7FFFFFFF:
                    continue  # a repeated or older frame is not new data
                self.dropped += gap - 1
            self.last_seq = seq
            self.frames += 1
            yield BoardFrame(seq, v[3], tuple(enc), (v[10], v[11], v[12]), (v[13], v[14], v[15]), v[16])


@dataclass(frozen=True)
class EncoderCalibration:
    """q_i = direction_i · (count_i − zero_i) · 2π/4096, wrapped to [−π, π)."""

    zero_counts: tuple[int, ...] = (2048,) * 6
    directions: tuple[int, ...] = (1,) * 6
    board_serial: str = "unknown"

    def __post_init__(self) -> None:
        if len(self.zero_counts) != 6 or len(self.directions) != 6:
            raise DeviceFault("calibration needs six zero offsets and six directions")
        if any(not 0 <= z <= 4095 for z in self.zero_counts) or any(d not in (1, -1) for d in self.directions):
            raise DeviceFault("zero offsets are counts 0…4095, directions ±1")

    def apply(self, counts: tuple[int, ...] | NDArray[np.int64], out: Array) -> Array:
        for i in range(6):
            d = (int(counts[i]) - self.zero_counts[i]) % 4096
            if d >= 2048:
                d -= 4096
            out[i] = self.directions[i] * d * (2.0 * math.pi / 4096.0)
        return out

    def counts_for(self, q_rad: Array) -> tuple[int, ...]:
        """Inverse of :meth:`apply` (used by the emulator): the raw counts for joint angles."""
        return tuple(
            (self.zero_counts[i] + self.directions[i] * round(float(q_rad[i]) / (2.0 * math.pi / 4096.0))) % 4096
            for i in range(6)
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(
            json.dumps(
                {"board_serial": self.board_serial, "zero_counts": list(self.zero_counts), "directions": list(self.directions)},
                indent=2,
            )
            + "\n",
            encoding="utf-8",
        )

    @classmethod
    def load(cls, path: str | Path) -> EncoderCalibration:
        try:
            d = json.loads(Path(path).read_text(encoding="utf-8"))
            return cls(tuple(d["zero_counts"]), tuple(d["directions"]), str(d.get("board_serial", "unknown")))
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise DeviceFault(f"cannot read encoder calibration {path}: {err}") from None


class SensorBoard(Lifecycle):
    """The board as the engine's :class:`SensorSource` (read only: it has nothing to write).

    ``read(frame)`` drains what the port has, keeps the newest valid frame, converts it to SI
    with the calibration and returns True when a new one arrived."""

    def __init__(self, port: str, calibration: EncoderCalibration | None = None, *, baud: int = 2_000_000) -> None:
        super().__init__(f"sensor board {port}")
        self.port = port
        self.calibration = calibration or EncoderCalibration()
        self.baud = baud
        self.parser = FrameParser()
        self._fd: int | None = None
        self._ser: object | None = None
        self._scratch = np.zeros(6)

    def configure(self) -> None:
        import serial  # type: ignore[import-untyped]

        try:
            ser = serial.Serial(self.port, self.baud, timeout=0)
        except (serial.SerialException, OSError) as err:
            raise DeviceFault(f"{self.name}: cannot open: {err}") from None
        self._ser = ser
        self._fd = ser.fileno()
        ser.reset_input_buffer()
        self.parser = FrameParser()
        self._to(DeviceState.INACTIVE)

    def activate(self) -> None:
        self._to(DeviceState.ACTIVE)

    def deactivate(self) -> None:
        self._to(DeviceState.INACTIVE)

    def close(self) -> None:
        if self._ser is not None:
            self._ser.close()  # type: ignore[attr-defined]
        self._ser = self._fd = None
        if self.state is not DeviceState.UNCONFIGURED:
            self._to(DeviceState.UNCONFIGURED)

    def read(self, frame: SensorFrame) -> bool:
        if self._fd is None:
            raise DeviceFault(f"{self.name}: read while {self.state.value}")
        newest: BoardFrame | None = None
        while select.select([self._fd], [], [], 0)[0]:
            try:
                data = os.read(self._fd, 4096)
            except OSError as err:
                raise DeviceFault(f"{self.name}: read failed ({err.strerror}); cable unplugged?") from None
            if not data:
                raise DeviceFault(f"{self.name}: the port closed (cable unplugged?)")
            for f in self.parser.feed(data):
                newest = f
        if newest is None:
            return False
        to_si(newest, self.calibration, frame)
        return True


def to_si(f: BoardFrame, cal: EncoderCalibration, frame: SensorFrame) -> None:
    """Fill an engine SensorFrame from a board frame (encoders, gyro, accel, seq, t, valid)."""
    frame.seq = f.seq
    frame.t_s = f.t_us * 1e-6
    cal.apply(f.encoders, frame.encoders_rad)
    for i in range(3):
        frame.accel_m_s2[i] = f.accel[i] / ACCEL_LSB_PER_G * G0
        frame.gyro_rad_s[i] = math.radians(f.gyro[i] / GYRO_LSB_PER_DPS)
    frame.valid = bool(f.status & 0x01) and bool(f.status & 0x02)
