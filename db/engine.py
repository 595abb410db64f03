"""Database engine and sessions, built from a URL at start-up (no module-level engine).

SQLite (the default, a file) runs in WAL mode with foreign keys on, so the service's writer and
readers do not block each other and a crash loses at most the transaction in flight. Any
SQLAlchemy URL works (``--db`` or ``TAWE_DB_URL``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sqlalchemy import event, make_url
from sqlalchemy.engine import Engine
from sqlmodel import Session, create_engine

from db.migrate import upgrade

__all__ = ["init_db", "make_engine", "session_scope"]


def _private_sqlite_file(url: str) -> None:
    """The database file (token hashes, subjects, the audit log) readable by its owner only:
    created 0600 (its directory 0700 when we create that too), an existing one narrowed to
    0600; SQLite gives its -wal and -shm files the database file's mode."""
    path = make_url(url).database
    if not path or path == ":memory:" or path.startswith("file:"):
        return
    p = Path(path)
    if not p.parent.exists():
        p.parent.mkdir(mode=0o700, parents=True)
    fd = os.open(p, os.O_CREAT | os.O_RDWR, 0o600)
    os.close(fd)
    for f in (p, p.with_name(p.name + "-wal"), p.with_name(p.name + "-shm")):
        if f.exists():
            f.chmod(0o600)


def make_engine(url: str) -> Engine:
    kw: dict[str, Any] = {}
    if url.startswith("sqlite"):
        kw["connect_args"] = {"check_same_thread": False, "timeout": 30}
        _private_sqlite_file(url)
    eng = create_engine(url, **kw)
    if url.startswith("sqlite"):

        @event.listens_for(eng, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

    return eng


def init_db(engine: Engine) -> None:
    """Bring the database to the current schema with the Alembic migrations (db/migrations)."""

    upgrade(engine.url.render_as_string(hide_password=False))


def session_scope(engine: Engine) -> Iterator[Session]:
    with Session(engine) as s:
        yield s
