"""Database: migrations match the models, WAL on SQLite, chunked samples round-trip; on SQLite
by default and on PostgreSQL under ``make test-postgres``."""

from __future__ import annotations

import numpy as np
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text
from sqlmodel import Session, SQLModel

from db.engine import init_db, make_engine
from db.models import Run, Subject
from db.models import Session as LabSession
from db.samples import ChunkWriter, iter_chunks

HEAD = "0011"


def test_migrations_create_exactly_the_models_schema(db_url: str) -> None:
    eng = make_engine(db_url)
    init_db(eng)
    init_db(eng)  # idempotent at head
    with eng.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), SQLModel.metadata)
        assert diff == [], diff
        if eng.dialect.name == "sqlite":
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == HEAD


def test_chunks_round_trip_and_count(db_url: str) -> None:
    eng = make_engine(db_url)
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


def test_upgrade_keeps_tokens_issued_before_labels_existed(db_url: str) -> None:
    from db.migrate import upgrade
    from server.auth import bootstrap_admin, hash_token, lookup

    upgrade(db_url, "0001")
    eng = make_engine(db_url)
    with eng.begin() as conn:
        conn.execute(text("""INSERT INTO "user" (name, role, created_at) VALUES ('old', 'operator', '2026-01-01')"""))
        conn.execute(
            text("INSERT INTO apitoken (user_id, token_sha256, created_at, revoked) VALUES (1, :h, '2026-01-01', false)"),
            {"h": hash_token("old-token")},
        )
    init_db(eng)
    who = lookup(eng, "old-token")
    assert who is not None and (who.name, who.role) == ("old", "operator")
    with eng.connect() as conn:  # a token from before labels and expiry: no label, never expires, a script's
        assert conn.execute(text("SELECT label, revoked_at, expires_at, kind FROM apitoken")).one() == ("", None, None, "script")
        # and its user has no password: it signs in with its token, as before
        assert conn.execute(text('SELECT password_hash, password_changed_at FROM "user"')).one() == (None, None)
    assert bootstrap_admin(eng, None) is not None  # no admin yet: one is generated
