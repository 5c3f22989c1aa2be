"""Run the Alembic migrations of ``migrations/`` from Python (``phenomvs serve`` and the tests call it)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

#: The repository root holds alembic.ini and migrations/ (this file is shared/phenomvs/store/migrate.py).
_ROOT = Path(__file__).resolve().parents[3]


def load_models():
    """The metadata of every table: imports each ``*models`` module of :mod:`phenomvs.store` (``models``,
    ``growth_models`` ...), since a table is in ``Base.metadata`` only once its module is imported."""
    import importlib
    import pkgutil

    import phenomvs.store as store
    from phenomvs.store.models import Base

    for module in pkgutil.iter_modules(store.__path__):
        if module.name.endswith("models"):
            importlib.import_module(f"phenomvs.store.{module.name}")
    return Base.metadata


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` that does not depend on the working directory."""
    ini = _ROOT / "alembic.ini"
    config = Config(str(ini)) if ini.is_file() else Config()
    config.set_main_option("script_location", str(_ROOT / "migrations"))
    # ConfigParser interpolation: a literal % in a password must be doubled.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Bring the database at ``url`` to ``revision`` (``alembic upgrade head``)."""
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Take the database at ``url`` back to ``revision`` (``base``: no tables)."""
    command.downgrade(alembic_config(url), revision)


def current(url: str) -> str | None:
    """The revision the database is at (None before the first migration)."""
    from alembic.runtime.migration import MigrationContext

    from phenomvs.store.db import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    finally:
        engine.dispose()
