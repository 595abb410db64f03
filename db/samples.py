"""Chunked columnar telemetry storage: rows (n, width) float64 in SampleChunk rows of at most
``chunk_rows`` cycles, committed with the run's sample count in one transaction, so a crash
loses at most the chunk in flight (DESIGN.md §7). The one writer and reader of SampleChunk."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import Run, SampleChunk

__all__ = ["CHUNK_ROWS", "ChunkWriter", "iter_chunks"]

CHUNK_ROWS = 250  # one second at 250 Hz
Array = NDArray[np.float64]


class ChunkWriter:
    """Buffers rows for one run; :meth:`flush` stores them in chunks (and ``extra`` objects such
    as events in the same transaction). ``cycle_col`` is the column holding the cycle index."""

    def __init__(self, db: Engine, run_id: int, *, cycle_col: int, chunk_rows: int = CHUNK_ROWS, seq: int = 0) -> None:
        self.db = db
        self.run_id = run_id
        self.cycle_col = cycle_col
        self.chunk_rows = chunk_rows
        self.seq = seq
        self._buf: list[Array] = []
        self.buffered = 0
        self.written = 0

    def add(self, rows: Array) -> None:
        if rows.shape[0]:
            self._buf.append(rows)
            self.buffered += rows.shape[0]

    def flush(self, extra: list[object] | None = None) -> int:
        """Write everything buffered; returns the number of rows written."""
        if not self.buffered and not extra:
            return 0
        n = 0
        with Session(self.db) as s:
            if self.buffered:
                data = np.vstack(self._buf)
                for k in range(0, data.shape[0], self.chunk_rows):
                    part = np.ascontiguousarray(data[k : k + self.chunk_rows])
                    s.add(
                        SampleChunk(
                            run_id=self.run_id,
                            seq=self.seq,
                            first_cycle=int(part[0, self.cycle_col]),
                            n_rows=part.shape[0],
                            width=part.shape[1],
                            data=part.tobytes(),
                        )
                    )
                    self.seq += 1
                n = data.shape[0]
                run = s.get(Run, self.run_id)
                if run is not None:
                    run.sample_count += n
                    s.add(run)
            for obj in extra or ():
                s.add(obj)
            s.commit()
        self._buf, self.buffered = [], 0
        self.written += n
        return n


def iter_chunks(s: Session, run_id: int, batch: int = 64) -> Iterator[Array]:
    """The run's rows chunk by chunk, in order, in constant memory: the chunks are fetched
    ``batch`` at a time (a server-side cursor where the database has one), as plain columns (no
    ORM objects kept by the session)."""
    q = (
        select(col(SampleChunk.n_rows), col(SampleChunk.width), col(SampleChunk.data))
        .where(SampleChunk.run_id == run_id)
        .order_by(col(SampleChunk.seq))
        .execution_options(yield_per=batch)
    )
    for n_rows, width, data in s.connection().execute(q):
        yield np.frombuffer(data, dtype=np.float64).reshape(n_rows, width)
