"""Response bodies sent after their request's database session has closed, in bounded memory:
a run's rows chunk by chunk on a session of their own, and a file written to a temporary file
then sent in pieces (Parquet and MAT exports: their layouts need the whole file first)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator
from typing import IO, Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session

from db.samples import iter_chunks

__all__ = ["file_blocks", "streamed_chunks"]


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
