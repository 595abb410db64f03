"""Table-driven CRC-16, MSB first, no reflection, no final XOR — the one kernel behind both wire
formats: Dynamixel Protocol 2.0 (polynomial 0x8005, initial 0) and the sensor board's
CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF)."""

from __future__ import annotations

__all__ = ["Crc16"]


class Crc16:
    """``Crc16(poly, init)(data)`` -> 16-bit CRC; the 256-entry table is built once."""

    def __init__(self, poly: int, init: int) -> None:
        self.init = init
        self.table = []
        for i in range(256):
            c = i << 8
            for _ in range(8):
                c = ((c << 1) ^ poly) if c & 0x8000 else (c << 1)
            self.table.append(c & 0xFFFF)

    def __call__(self, data: bytes | bytearray | memoryview, crc: int | None = None) -> int:
        t = self.table
        c = self.init if crc is None else crc
        for b in bytes(data):
            c = ((c << 8) ^ t[((c >> 8) ^ b) & 0xFF]) & 0xFFFF
        return c
