"""Response bodies sent after their request's database session has closed, in bounded memory:
a run's rows chunk by chunk on a session of their own, and a file written to a temporary file
then sent in pieces (Parquet and MAT exports: their layouts need the whole file first); the
Parquet writer of a run's samples (the run export and the subject export)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator
from typing import IO, Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session

from db.samples import iter_chunks
from tawe_engine.telemetry import TELEMETRY

__all__ = ["EXPORT_ROW_GROUP", "file_blocks", "streamed_chunks", "write_parquet"]


def streamed_chunks(db: Engine, run_id: int) -> Iterator[np.ndarray]:
    """The run's rows chunk by chunk on a session of their own: constant memory whatever the
    run's length."""
    with Session(db) as s:
        yield from iter_chunks(s, run_id)


def file_blocks(write: Callable[[IO[bytes]], Any], block: int = 1 << 20) -> Iterator[bytes]:
    """What ``write(f)`` puts in a temporary file, sent in ``block``-byte pieces."""
    with tempfile.TemporaryFile() as f:
        write(f)
        f.seek(0)
        while piece := f.read(block):
            yield piece


EXPORT_ROW_GROUP = 10_000  # samples per Parquet row group (40 s at 250 Hz, 6 MB of float64)


def write_parquet(f: Any, chunks: Iterator[np.ndarray]) -> None:
    """The run as Parquet into ``f``: a row group per EXPORT_ROW_GROUP samples as the chunks
    arrive (memory bounded by one row group)."""
    import pyarrow as pa  # the Parquet export only
    import pyarrow.parquet as pq

    names = TELEMETRY.column_names()
    schema = pa.schema([(n, pa.float64()) for n in names])
    with pq.ParquetWriter(f, schema, compression="zstd") as w:
        pending: list[np.ndarray] = []
        n = 0

        def flush() -> None:
            data = np.vstack(pending)
            w.write_table(pa.table({name: data[:, k] for k, name in enumerate(names)}, schema=schema))
            pending.clear()

        for rows in chunks:
            pending.append(rows)
            n += rows.shape[0]
            if n >= EXPORT_ROW_GROUP:
                flush()
                n = 0
        if pending:
            flush()  # (a run without samples is a file with the schema and no row group)
