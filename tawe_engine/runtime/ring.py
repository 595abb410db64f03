"""Telemetry out of the worker: a single-writer ring of fixed-layout float64 rows in shared
memory (no pickling per frame, DESIGN.md §2).

Layout of the segment: a header of 4 int64 — [write_count, width, capacity, layout tag] —
then ``capacity × width`` float64. The writer stores row k in slot k mod capacity and only then
publishes ``write_count = k + 1``. A reader remembers how many rows it has consumed; a reader
that falls more than ``capacity`` rows behind loses the oldest (counted as ``dropped``) and never
blocks or slows the writer. After copying, the reader re-checks the count and discards rows the
writer may have overwritten meanwhile, so it never returns a torn row. The worker creates and
unlinks the segment; spawned processes share one resource tracker, so readers attach plainly.
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np
from numpy.typing import NDArray

__all__ = ["RingReader", "TelemetryRing"]

Array = NDArray[np.float64]
_HEADER = 4


class TelemetryRing:
    """Create (writer side) or attach (``name=``) a ring of ``capacity`` rows of ``width``."""

    def __init__(self, width: int, capacity: int = 4096, *, name: str | None = None, tag: int = 0) -> None:
        if name is None:
            size = 8 * (_HEADER + capacity * width)
            self.shm = shared_memory.SharedMemory(create=True, size=size)
            self.owner = True
            hdr = np.ndarray((_HEADER,), dtype=np.int64, buffer=self.shm.buf)
            hdr[:] = (0, width, capacity, tag)
        else:
            self.shm = shared_memory.SharedMemory(name=name)
            self.owner = False
            hdr = np.ndarray((_HEADER,), dtype=np.int64, buffer=self.shm.buf)
            if int(hdr[1]) != width:
                raise ValueError(f"ring {name} has rows of {int(hdr[1])} values, expected {width}")
            capacity = int(hdr[2])
        self._hdr = hdr
        self.width = width
        self.capacity = capacity
        self.tag = int(hdr[3])
        self._data = np.ndarray((capacity, width), dtype=np.float64, buffer=self.shm.buf, offset=8 * _HEADER)

    @property
    def name(self) -> str:
        return self.shm.name

    @property
    def count(self) -> int:
        return int(self._hdr[0])

    def push(self, row: Array) -> None:
        k = int(self._hdr[0])
        self._data[k % self.capacity] = row
        self._hdr[0] = k + 1

    def reader(self, *, from_start: bool = False) -> RingReader:
        return RingReader(self, 0 if from_start else self.count)

    def close(self) -> None:
        del self._data, self._hdr
        self.shm.close()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


class RingReader:
    """Consumes rows in order; ``read(max_rows)`` -> (rows (n, width) copy, first index)."""

    def __init__(self, ring: TelemetryRing, start: int) -> None:
        self.ring = ring
        self.next = start
        self.dropped = 0

    def read(self, max_rows: int | None = None) -> tuple[Array, int]:
        r = self.ring
        end = r.count
        start = self.next
        if end - start > r.capacity:
            self.dropped += end - start - r.capacity
            start = end - r.capacity
        if max_rows is not None and end - start > max_rows:
            end = start + max_rows
        n = end - start
        if n <= 0:
            return np.empty((0, r.width)), start
        idx = np.arange(start, end) % r.capacity
        rows = r._data[idx]
        after = r.count
        # slots overwritten while copying, and the one the writer may be filling now (row `after`,
        # counted only once complete, shares its slot with row `after - capacity`): a reader a
        # whole ring behind would otherwise copy a torn row
        lost = max(0, after + 1 - r.capacity - start)
        if lost:
            lost = min(lost, n)
            self.dropped += lost
            rows = rows[lost:]
            start += lost
        self.next = end
        return rows, start
