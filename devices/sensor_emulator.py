"""A byte-level sensor-board emulator: frames of :mod:`devices.sensor_board` at 250 Hz on the
master side of a pty, on absolute deadlines, from a ``source(t) -> (q_exo (6,), gyro (3,),
accel (3,))`` in SI. Fault injection over a pipe (``FaultCommand`` of the servo emulator):
``drop`` (skip N frames: a gap in seq), ``corrupt`` (flip a byte in the next N), ``garbage`` (N
random bytes before the next frame), ``disconnect`` (close the pty)."""

from __future__ import annotations

import math
import os
import select
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from devices.dxl.emulator import FaultCommand
from devices.sensor_board import ACCEL_LSB_PER_G, G0, GYRO_LSB_PER_DPS, BoardFrame, EncoderCalibration, encode_frame

__all__ = ["Source", "frame_from_si", "serve_board", "still_source"]

Array = NDArray[np.float64]
Source = Callable[[float], tuple[Array, Array, Array]]


def still_source(t: float) -> tuple[Array, Array, Array]:
    """A board lying still and level, joints at a slow sine (for self-tests)."""
    q = np.array([0.3 * math.sin(0.5 * t), 0.2 * math.sin(0.3 * t), 0.1, -0.1, 0.05, 0.0])
    return q, np.zeros(3), np.array([0.0, 0.0, G0])


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v)))


def frame_from_si(seq: int, t: float, q: Array, gyro: Array, accel: Array, cal: EncoderCalibration) -> BoardFrame:
    return BoardFrame(
        seq=seq,
        t_us=round(t * 1e6),
        encoders=cal.counts_for(q),
        accel=(
            _i16(accel[0] / G0 * ACCEL_LSB_PER_G),
            _i16(accel[1] / G0 * ACCEL_LSB_PER_G),
            _i16(accel[2] / G0 * ACCEL_LSB_PER_G),
        ),
        gyro=tuple(_i16(math.degrees(float(w)) * GYRO_LSB_PER_DPS) for w in gyro),  # type: ignore[arg-type]
        status=0x03,
    )


def serve_board(
    master_fd: int,
    source: Source = still_source,
    control: Connection | None = None,
    *,
    rate_hz: float = 250.0,
    calibration: EncoderCalibration | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Stream until "stop"/"disconnect" or the pipe closes; returns {"frames", "dropped"}."""
    cal = calibration or EncoderCalibration()
    rng = np.random.default_rng(seed)
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    seq = 0
    drop = corrupt = garbage = 0
    sent = dropped = 0
    try:
        while True:
            deadline = t0 + k * period
            while True:
                wait = deadline - time.monotonic()
                r = select.select([control] if control is not None else [], [], [], max(wait, 0.0))[0]
                if r and control is not None:
                    try:
                        msg = control.recv()
                    except EOFError:
                        return {"frames": sent, "dropped": dropped}
                    if msg == "stop" or (isinstance(msg, FaultCommand) and msg.kind == "disconnect"):
                        return {"frames": sent, "dropped": dropped}
                    if isinstance(msg, FaultCommand):
                        if msg.kind == "drop":
                            drop += msg.count
                        elif msg.kind == "corrupt":
                            corrupt += msg.count
                        elif msg.kind == "garbage":
                            garbage += msg.count
                        control.send("ok")
                    continue
                if wait <= 0:
                    break
            t = k * period
            k += 1
            q, gyro, acc = source(t)
            pkt = encode_frame(frame_from_si(seq, t, q, gyro, acc, cal))
            seq += 1
            if drop:
                drop -= 1
                dropped += 1
                continue
            if corrupt:
                corrupt -= 1
                b = bytearray(pkt)
                b[20] ^= 0x10
                pkt = bytes(b)
            if garbage:
                pkt = rng.integers(0, 256, garbage, dtype=np.uint8).tobytes() + pkt
                garbage = 0
            try:
                os.write(master_fd, pkt)
            except BlockingIOError:
                dropped += 1  # the host is not reading: the board's USB buffer overflows
                continue
            sent += 1
    finally:
        os.close(master_fd)
