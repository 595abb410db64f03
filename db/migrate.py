"""Schema migrations with Alembic (db/migrations, one revision per schema change since the
first table). ``upgrade(url)`` brings any database to the current schema; the service runs it
at start-up."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

__all__ = ["alembic_config", "revision", "upgrade"]

HERE = Path(__file__).resolve().parent


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(HERE / "migrations"))
    # the option goes through configparser interpolation: a URL-encoded password or socket path
    # ("%2Ftmp") must have its '%' doubled
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, rev: str = "head") -> None:
    command.upgrade(alembic_config(url), rev)


def revision(url: str, message: str) -> None:
    """Autogenerate a new revision against a database at the current head (developers only)."""
    command.revision(alembic_config(url), message=message, autogenerate=True)
