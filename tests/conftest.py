"""Shared test configuration: property tests are derandomized so the suite is deterministic; every
test that needs a database gets a fresh one (``db_url``)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import settings
from sqlalchemy import create_engine, make_url, text

settings.register_profile("tawe", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("tawe")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests on the wall clock (``realtime``: engine workers, emulators, the rig, the browser)
    run one after another on one xdist worker (``--dist loadgroup``), so they never share the
    machine's two cores with each other; the numerical tests spread over the rest."""
    for item in items:
        if item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group("wallclock"))


@contextmanager
def fresh_database(tmp_dir: Path) -> Iterator[str]:
    """The URL of a new, empty database: an SQLite file in ``tmp_dir``, or, when
    ``TAWE_TEST_POSTGRES_URL`` is set (``make test-postgres``), a new PostgreSQL database that is
    dropped afterwards."""
    server = os.environ.get("TAWE_TEST_POSTGRES_URL")
    if not server:
        yield f"sqlite:///{tmp_dir / 'tawe.db'}"
        return
    name = f"tawe_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield make_url(server).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture
def db_url(tmp_path: Path) -> Iterator[str]:
    """A fresh database for one test (:func:`fresh_database`)."""
    with fresh_database(tmp_path) as url:
        yield url
