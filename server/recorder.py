"""The run recorder: a consumer of one engine worker's stream. It reads the worker's telemetry
ring from its first row and its events, and stores them in the database as SampleChunks and
Events (db.samples.ChunkWriter: at most one second of cycles per chunk, committed at once, so a
crash loses at most the chunk in flight). Rows the ring overwrote before they were read are
counted and recorded as a ``data`` event at the gap, never silent."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.engine import Engine

from db.models import Event, json_safe
from db.samples import CHUNK_ROWS, ChunkWriter
from tawe_engine.runtime.worker import EngineWorker
from tawe_engine.telemetry import TELEMETRY

__all__ = ["FLUSH_EVERY_S", "RunRecorder"]

FLUSH_EVERY_S = 1.0  # a partial chunk is stored after this long


class RunRecorder:
    """Stores what the worker of run ``run_id`` records; :meth:`drain` from one thread at a time
    (it locks)."""

    def __init__(self, db: Engine, run_id: int, worker: EngineWorker) -> None:
        self.db = db
        self.run_id = run_id
        self.worker = worker
        self.latest: NDArray[np.float64] = np.full(TELEMETRY.width, np.nan)  # the newest row read
        self.samples_dropped = 0  # rows the ring overwrote before they were read
        self._writer: ChunkWriter | None = None
        self._reader: Any = None
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()

    def drain(self, *, final: bool) -> NDArray[np.float64]:
        """Read every new row and event and store them (a chunk when one is full, when events
        came, after FLUSH_EVERY_S, or everything with ``final``); the rows read, (n, width)."""
        with self._lock:
            return self._drain(final)

    def _drain(self, final: bool) -> NDArray[np.float64]:
        if self._writer is None:
            self._writer = ChunkWriter(self.db, self.run_id, cycle_col=TELEMETRY.slices["cycle"].start)
        ring = self.worker.ring
        lost = 0
        rows = np.empty((0, TELEMETRY.width))
        if ring is not None:
            if self._reader is None:
                self._reader = ring.reader(from_start=True)
            before = self._reader.dropped
            rows, _ = self._reader.read()
            if rows.shape[0]:
                self.latest = rows[-1].copy()
                self._writer.add(rows)
            lost = self._reader.dropped - before
        events = self.worker.events(clear=True)
        if lost:  # the ring overran this reader: never silent
            self.samples_dropped += lost
            # at the first row after the gap (a read can lose every row it copied, even the
            # first one of the run: then there is no time yet, and the event is at 0)
            t_col = TELEMETRY.slices["t_s"].start
            t_gap = float(rows[0, t_col]) if rows.shape[0] else float(self.latest[t_col])
            events.append(
                {
                    "t_s": t_gap if math.isfinite(t_gap) else 0.0,
                    "kind": "data",
                    "cause": "samples dropped",
                    "values": {"rows": int(lost)},
                }
            )
        now = time.monotonic()
        w = self._writer
        if (
            w.buffered >= CHUNK_ROWS
            or events
            or (final and w.buffered)
            or (w.buffered and now - self._last_flush >= FLUSH_EVERY_S)
        ):
            w.flush(
                [
                    Event(
                        run_id=self.run_id,
                        t_s=float(e["t_s"]),
                        kind=str(e["kind"]),
                        cause=str(e["cause"]),
                        values=json_safe(e["values"]),
                    )
                    for e in events
                ]
            )
            self._last_flush = now
        return rows
