"""Database: migrations match the models, WAL on SQLite, chunked samples round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text
from sqlmodel import Session, SQLModel

from db.engine import init_db, make_engine
from db.models import Run, Subject
from db.models import Session as LabSession
from db.samples import ChunkWriter, iter_chunks


def test_migrations_create_exactly_the_models_schema(tmp_path: Path) -> None:
    eng = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    init_db(eng)
    init_db(eng)  # idempotent at head
    with eng.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), SQLModel.metadata)
        assert diff == [], diff
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0001"


def test_chunks_round_trip_and_count(tmp_path: Path) -> None:
    eng = make_engine(f"sqlite:///{tmp_path / 's.db'}")
    init_db(eng)
    with Session(eng) as s:
        subj = Subject(code="x")
        s.add(subj)
        s.commit()
        ses = LabSession(subject_id=subj.id or 0)
        s.add(ses)
        s.commit()
        run = Run(session_id=ses.id or 0, scenario={})
        s.add(run)
        s.commit()
        rid = run.id or 0
    rows = np.random.default_rng(1).normal(size=(1234, 9))
    rows[:, 1] = np.arange(1234)
    w = ChunkWriter(eng, rid, cycle_col=1, chunk_rows=100)
    for k in range(0, 1234, 37):
        w.add(rows[k : k + 37])
        if w.buffered >= 100:
            w.flush()
    w.flush()
    with Session(eng) as s:
        back = np.vstack(list(iter_chunks(s, rid)))
        assert s.get(Run, rid).sample_count == 1234  # type: ignore[union-attr]
    np.testing.assert_array_equal(back, rows)
