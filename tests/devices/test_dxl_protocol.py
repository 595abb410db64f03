"""Protocol 2.0 framing (devices.dxl.protocol): CRC against dynamixel-sdk's, stuffing round
trips, and a fuzzed stream parser that never invents a packet."""

from __future__ import annotations

from typing import Any

from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.dxl.protocol import HEADER, Inst, Packet, PacketParser, crc16, encode, stuff, unstuff

SDK = Protocol2PacketHandler()


@given(st.binary(min_size=1, max_size=300))
def test_crc_equals_the_sdks(data: bytes) -> None:
    assert crc16(data) == SDK.updateCRC(0, list(data), len(data))


@given(st.binary(max_size=200))
def test_stuffing_round_trips_and_removes_the_header_pattern(body: bytes) -> None:
    s = stuff(body)
    assert unstuff(s) == body
    # after stuffing, FF FF FD is always followed by FD, so no header can appear inside a packet
    i = s.find(b"\xff\xff\xfd")
    while i >= 0:
        assert s[i + 3 : i + 4] == b"\xfd"
        i = s.find(b"\xff\xff\xfd", i + 4)


def test_a_known_packet_matches_the_e_manual_example() -> None:
    # e-Manual Protocol 2.0, "Ping" example: ID 1 -> FF FF FD 00 01 03 00 01 19 4E
    assert encode(1, Inst.PING) == bytes.fromhex("fffffd0001030001194e")


packets = st.builds(
    lambda i, inst, params, status: Packet(i, Inst.STATUS if status else inst, params, 0 if status else None),
    st.integers(0, 0xFD),
    st.sampled_from([Inst.PING, Inst.READ, Inst.WRITE, Inst.SYNC_READ, Inst.SYNC_WRITE]),
    st.binary(max_size=40),
    st.booleans(),
)


@settings(max_examples=300)
@given(st.lists(st.tuples(st.binary(max_size=20), packets), max_size=8), st.integers(1, 17))
def test_the_parser_recovers_every_packet_and_invents_none(stream: list[tuple[bytes, Packet]], chunk: int) -> None:
    data = b"".join(g + encode(p.dxl_id, p.inst, p.params, error=p.error) for g, p in stream)
    parser = PacketParser()
    got = [q for k in range(0, len(data), chunk) for q in parser.feed(data[k : k + chunk])]
    sent = [p for _, p in stream]
    # every accepted packet was sent, in order
    it = iter(sent)
    assert all(any(q == p for p in it) for q in got)
    if not any(HEADER[:1] in g for g, _ in stream):  # garbage without FF cannot fake a header
        assert got == sent


@settings(max_examples=200)
@given(st.binary(max_size=400))
def test_noise_yields_only_what_it_literally_contains(noise: bytes) -> None:
    parser = PacketParser()
    out = list(parser.feed(noise))
    if HEADER not in noise:
        assert out == []
    for p in out:  # a packet can only come out if its exact bytes, CRC included, are in the stream
        assert encode(p.dxl_id, p.inst, p.params, error=p.error) in noise
    assert len(parser.buf) <= max(3, len(noise))


# ---------------------------------------------------------------- the driver's status handling
class _Wire:
    """An in-memory serial line for the driver: whatever the test queued is what the servo said."""

    def __init__(self, data: bytes) -> None:
        self.data = bytearray(data)

    def read(self, n: int) -> bytes:
        out = bytes(self.data[:n])
        del self.data[:n]
        return out


def _bus_on(wire: _Wire) -> Any:
    from devices.dxl.bus import BusConfig, ServoBus

    bus = ServoBus(BusConfig(port="/dev/null-fuzz", retries=0, feedback_retries=0, latency_ms=0.2))
    p = bus.port
    p.readPort = wire.read  # type: ignore[method-assign]
    p.writePort = lambda pkt: len(pkt)  # type: ignore[method-assign]
    p.clearPort = lambda: None  # type: ignore[method-assign]
    return bus


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=60), st.integers(0, 255), st.booleans(), st.binary(max_size=30), st.integers(0, 2))
def test_a_read_returns_only_a_value_that_was_sent(pre: bytes, value: int, send: bool, post: bytes, dxl_id_off: int) -> None:
    import time as _t

    from devices.dxl.control_table import Item
    from tawe_engine.errors import DeviceFault

    sent = encode(1 + dxl_id_off, Inst.STATUS, bytes([value]), error=0) if send else b""
    bus = _bus_on(_Wire(pre + sent + post))
    c0 = _t.process_time()
    try:
        got = bus.read(1, Item.HARDWARE_ERROR_STATUS)
    except DeviceFault:
        got = None
    # no hang: the read ends at its packet timeout (~0.5 ms). CPU time, not the wall clock: a
    # background pass (SCHED_IDLE) may wait over a second for the CPU, a spinning loop would burn it
    assert _t.process_time() - c0 < 1.0
    if got is not None:  # accepted: it must be the packet sent, from the servo asked, of the right shape
        assert send and dxl_id_off == 0 and got == value


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.binary(max_size=40), min_size=2, max_size=2),
    st.lists(st.binary(min_size=10, max_size=10), min_size=2, max_size=2),
    st.booleans(),
)
def test_the_feedback_sync_read_takes_only_complete_packets_from_the_servos_asked(
    garbage: list[bytes], data: list[bytes], truncate: bool
) -> None:
    from tawe_engine.errors import DeviceFault

    pk = [encode(i + 1, Inst.STATUS, data[i], error=0) for i in range(2)]
    if truncate:
        pk[1] = pk[1][:-3]
    bus = _bus_on(_Wire(garbage[0] + pk[0] + garbage[1] + pk[1]))
    try:
        bus.read_feedback()
        ok = True
    except DeviceFault:
        ok = False
    if ok:
        assert not truncate
        assert bus._read.data_dict[1] == list(data[0]) and bus._read.data_dict[2] == list(data[1])
