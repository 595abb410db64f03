"""The sensor-board frame (devices.sensor_board): CRC, round trips, a fuzzed parser that never
accepts a frame that was not sent, drop counting, calibration; the board driver against the
emulator on a pty."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.dxl.emulator import FaultCommand
from devices.emulate import emulated_board
from devices.sensor_board import G0, BoardFrame, EncoderCalibration, FrameParser, SensorBoard, crc16_ccitt, encode_frame
from tawe_engine.errors import DeviceFault
from tawe_engine.io import SensorFrame

pytestmark = pytest.mark.realtime  # the board emulator streams at 250 Hz on the wall clock

frames = st.builds(
    BoardFrame,
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.tuples(*[st.integers(0, 4095)] * 6),
    st.tuples(*[st.integers(-32768, 32767)] * 3),
    st.tuples(*[st.integers(-32768, 32767)] * 3),
    st.integers(0, 3),
)


def test_crc_is_ccitt_false() -> None:
    assert crc16_ccitt(b"123456789") == 0x29B1  # the catalogued check value


@given(frames)
def test_a_frame_round_trips(f: BoardFrame) -> None:
    b = encode_frame(f)
    assert len(b) == 40
    assert list(FrameParser().feed(b)) == [f]


@settings(max_examples=300)
@given(st.lists(st.tuples(st.binary(max_size=50), frames), max_size=8), st.integers(1, 23), st.data())
def test_the_parser_never_accepts_a_frame_that_was_not_sent(
    stream: list[tuple[bytes, BoardFrame]], chunk: int, data: st.DataObject
) -> None:
    blobs = []
    for g, f in stream:
        b = bytearray(encode_frame(f))
        if data.draw(st.booleans()):  # corrupt some frames on the way
            b[data.draw(st.integers(2, 39))] ^= data.draw(st.integers(1, 255))
        blobs.append(g + bytes(b))
    raw = b"".join(blobs)
    p = FrameParser()
    got = [f for k in range(0, len(raw), chunk) for f in p.feed(raw[k : k + chunk])]
    sent = [f for _, f in stream]
    it = iter(sent)
    assert all(any(g == s for s in it) for g in got)  # a subsequence of what was sent


def test_drops_are_counted_from_sequence_gaps_across_the_wrap() -> None:
    p = FrameParser()
    seqs = [2**32 - 2, 2**32 - 1, 0, 3, 4, 4, 2]  # 1 and 2 missing; a repeat and an old frame ignored
    out = [f.seq for s in seqs for f in p.feed(encode_frame(BoardFrame(s, 0, (0,) * 6, (0, 0, 0), (0, 0, 0), 3)))]
    assert out == [2**32 - 2, 2**32 - 1, 0, 3, 4]
    assert p.dropped == 2


def test_calibration_round_trips_and_is_stored_with_the_device(tmp_path: Path) -> None:
    cal = EncoderCalibration((100, 2048, 4000, 0, 3000, 1234), (1, -1, 1, -1, 1, 1), "teensy-42")
    q = np.array([0.3, -1.2, 2.9, -3.0, 0.0, 1.0])
    out = cal.apply(cal.counts_for(q), np.zeros(6))
    np.testing.assert_allclose(out, q, atol=math.pi / 4096)
    cal.save(tmp_path / "cal.json")
    assert EncoderCalibration.load(tmp_path / "cal.json") == cal
    with pytest.raises(DeviceFault, match="directions"):
        EncoderCalibration((0,) * 6, (1, 1, 1, 1, 1, 2))
    with pytest.raises(DeviceFault, match="cannot read"):
        EncoderCalibration.load(tmp_path / "missing.json")


def test_the_board_streams_si_frames_and_detects_faults() -> None:
    with emulated_board() as emu:
        board = SensorBoard(emu.path)
        frame = SensorFrame()
        with pytest.raises(DeviceFault, match="unconfigured"):
            board.read(frame)
        board.configure()
        try:
            # 100 new frames (0.4 s of stream), however long this VM takes to deliver them: the
            # stream is under test, not its pace (a fixed 0.5 s window once saw 80 in CI)
            deadline = time.monotonic() + 30.0  # a guard against a hang, not a rate
            got = 0
            while got < 100 and time.monotonic() < deadline:
                got += board.read(frame)
                time.sleep(0.004)
            assert got == 100 and board.parser.dropped == 0 and board.parser.crc_errors == 0
            assert frame.valid
            np.testing.assert_allclose(frame.accel_m_s2, [0.0, 0.0, G0], atol=G0 / 4096)  # level, still
            np.testing.assert_allclose(frame.encoders_rad[2:4], [0.1, -0.1], atol=2 * math.pi / 4096)
            emu.fault(FaultCommand("drop", 3))
            emu.fault(FaultCommand("corrupt", 1))
            time.sleep(0.1)
            board.read(frame)
            assert board.parser.dropped == 3 + 1  # the corrupted frame is lost too: a gap of one more
            assert board.parser.crc_errors == 1
            emu.fault(FaultCommand("disconnect"))
            time.sleep(0.05)
            with pytest.raises(DeviceFault, match="cable"):
                for _ in range(10):
                    board.read(frame)
                    time.sleep(0.01)
        finally:
            board.close()
