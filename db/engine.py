"""Database engine and sessions, built from a URL at start-up (no module-level engine).

SQLite (the default, a file) runs in WAL mode with foreign keys on, so the service's writer and
readers do not block each other and a crash loses at most the transaction in flight. Any
SQLAlchemy URL works (``--db`` or ``TAWE_DB_URL``).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from sqlalchemy import event
from sqlalchemy.engine import Engine
from sqlmodel import Session, create_engine

from db.migrate import upgrade

__all__ = ["init_db", "make_engine", "session_scope"]


def make_engine(url: str) -> Engine:
    kw: dict[str, Any] = {}
    if url.startswith("sqlite"):
        kw["connect_args"] = {"check_same_thread": False, "timeout": 30}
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
