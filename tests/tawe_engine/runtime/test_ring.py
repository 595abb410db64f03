"""The shared-memory telemetry ring: order, wrap-around, drops, attach by name."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.runtime.ring import TelemetryRing


def test_rows_come_back_in_order_across_the_wrap() -> None:
    ring = TelemetryRing(3, capacity=8)
    try:
        rd = ring.reader()
        got = []
        for k in range(20):
            ring.push(np.array([k, 2 * k, 3 * k], float))
            if k % 3 == 2:
                rows, first = rd.read()
                assert first == len(got)
                got.extend(rows[:, 0].tolist())
        rows, _ = rd.read()
        got.extend(rows[:, 0].tolist())
        assert got == list(range(20)) and rd.dropped == 0
    finally:
        ring.close()


def test_a_slow_reader_loses_the_oldest_rows_and_counts_them() -> None:
    ring = TelemetryRing(2, capacity=16)
    try:
        rd = ring.reader()
        for k in range(50):
            ring.push(np.array([k, -k], float))
        rows, first = rd.read()
        # a whole ring behind: row 34 shares its slot with row 50, which the writer may be
        # filling right now, so it is given up as well (see the next test)
        assert rd.dropped == 35 and first == 35
        np.testing.assert_array_equal(rows[:, 0], np.arange(35, 50))
        rows, first = rd.read(max_rows=5)
        assert rows.shape == (0, 2)
    finally:
        ring.close()


def test_a_reader_a_whole_ring_behind_never_returns_the_row_being_written() -> None:
    """The writer fills row k's slot, then counts it. A reader that is a whole ring behind copies
    the slot of row k − capacity while row k may be half written there: that row is dropped
    (counted), not returned torn."""
    ring = TelemetryRing(2, capacity=8)
    try:
        rd = ring.reader(from_start=True)
        for k in range(8):
            ring.push(np.array([k, -k], float))
        ring._data[8 % 8, 0] = 8.0  # the writer half way through row 8 (not counted yet)
        rows, first = rd.read()
        assert first == 1 and rd.dropped == 1
        np.testing.assert_array_equal(rows, [[k, -k] for k in range(1, 8)])
    finally:
        ring.close()


def test_attach_by_name_sees_the_writer() -> None:
    ring = TelemetryRing(4, capacity=32, tag=7)
    try:
        other = TelemetryRing(4, name=ring.name)
        assert other.capacity == 32 and other.tag == 7
        rd = other.reader(from_start=True)
        ring.push(np.arange(4.0))
        rows, _ = rd.read()
        np.testing.assert_array_equal(rows, [np.arange(4.0)])
        with pytest.raises(ValueError, match="rows of 4 values"):
            TelemetryRing(5, name=ring.name)
        other.close()
    finally:
        ring.close()
