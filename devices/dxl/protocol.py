"""Dynamixel Protocol 2.0 framing (ROBOTIS e-Manual, "DYNAMIXEL Protocol 2.0": Instruction
Packet, Status Packet, Byte Stuffing, CRC), written for the emulator and the tests — the driver
itself talks through dynamixel-sdk.

Packet (little-endian)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM … | CRC_L CRC_H

LEN counts INST, the (stuffed) parameters and the CRC. Byte stuffing: wherever FF FF FD occurs
from INST on, an FD is inserted after it. The CRC-16 (polynomial 0x8005, initial value 0, no
reflection) covers everything from the header to the last stuffed parameter. A status packet has
INST = 0x55 and an ERROR byte before its parameters (bit 7: hardware-error alert; bits 0-6: the
error number below).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from devices.crc import Crc16

__all__ = [
    "BROADCAST_ID",
    "Inst",
    "Packet",
    "PacketParser",
    "StatusError",
    "crc16",
    "encode",
    "stuff",
    "unstuff",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_LEN = 1024


class Inst:
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REBOOT = 0x08
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83


class StatusError:
    """Error numbers of the status packet's ERROR field (bits 0-6); ALERT is bit 7."""

    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7
    ALERT = 0x80


_CRC = Crc16(0x8005, 0)


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 with polynomial 0x8005, MSB first, initial value ``crc``."""
    return _CRC(data, crc)


def stuff(body: bytes) -> bytes:
    """Insert FD after every FF FF FD."""
    out = bytearray()
    run = 0  # how far into FF FF FD we are
    for b in body:
        out.append(b)
        if run == 2 and b == 0xFD:
            out.append(0xFD)
            run = 0
        elif b == 0xFF:
            run = min(run + 1, 2)
        else:
            run = 0
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the FD inserted after every FF FF FD."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        out.append(body[i])
        if i >= 2 and body[i] == 0xFD and body[i - 1] == 0xFF and body[i - 2] == 0xFF and i + 1 < n and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def encode(dxl_id: int, inst: int, params: bytes = b"", *, error: int | None = None) -> bytes:
    """A complete packet; ``error`` given makes it a status packet (INST 0x55, ERROR byte)."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"ID {dxl_id} out of range 0..254")
    body = bytes([inst]) + (bytes([error]) if error is not None else b"") + params
    body = stuff(body)
    length = len(body) + 2
    pkt = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    c = crc16(pkt)
    return pkt + bytes([c & 0xFF, c >> 8])


@dataclass(frozen=True)
class Packet:
    """A decoded packet; ``error`` is None for instruction packets."""

    dxl_id: int
    inst: int
    params: bytes
    error: int | None = None


class PacketParser:
    """Incremental parser: ``feed(bytes)`` yields every complete, CRC-valid packet.

    Garbage before a header is skipped (counted in ``skipped``); a packet with a bad CRC or an
    impossible length is dropped (``crc_errors`` / ``bad_length``) and the search resumes one
    byte after its header, so a corrupted packet never swallows the next one."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.crc_errors = 0
        self.bad_length = 0
        self.skipped = 0

    def feed(self, data: bytes) -> Iterator[Packet]:
        self.buf.extend(data)
        buf = self.buf
        while True:
            i = buf.find(HEADER)
            if i < 0:
                keep = 3 if len(buf) >= 3 else len(buf)  # a header may straddle two reads
                self.skipped += len(buf) - keep
                del buf[: len(buf) - keep]
                return
            if i:
                self.skipped += i
                del buf[:i]
            if len(buf) < 7:
                return
            length = buf[5] | buf[6] << 8
            if length < 3 or length > MAX_LEN:
                self.bad_length += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return
            pkt = bytes(buf[:total])
            if crc16(pkt[:-2]) != (pkt[-2] | pkt[-1] << 8):
                self.crc_errors += 1
                del buf[:1]
                continue
            del buf[:total]
            body = unstuff(pkt[7:-2])
            inst = body[0]
            if inst == Inst.STATUS:
                if len(body) < 2:
                    self.bad_length += 1
                    continue
                yield Packet(pkt[4], inst, body[2:], body[1])
            else:
                yield Packet(pkt[4], inst, body[1:])
