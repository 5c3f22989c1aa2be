"""Alembic environment: the database URL is the ``sqlalchemy.url`` set by ``phenomvs.store.migrate``, else
``DATABASE_URL`` / the embedded default of :class:`phenomvs.store.settings.ServiceSettings`."""

from __future__ import annotations

from alembic import context

from phenomvs.store.db import make_engine
from phenomvs.store.migrate import load_models
from phenomvs.store.settings import ServiceSettings

config = context.config
target_metadata = load_models()  # every *models module of phenomvs.store, for autogenerate


def _url() -> str:
    return config.get_main_option("sqlalchemy.url") or ServiceSettings.from_env().database_url


def run_migrations_offline() -> None:
    """Emit SQL to stdout (``alembic upgrade head --sql``) without a database connection."""
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True,
                      render_as_batch=_url().startswith("sqlite"))
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:  # handed over by a caller that owns the connection (tests)
        _run(connection)
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as connection:
            _run(connection)
    finally:
        engine.dispose()


def _run(connection) -> None:  # noqa: ANN001 - a SQLAlchemy Connection
    # SQLite cannot ALTER most things: batch mode rebuilds the table (later migrations need it).
    context.configure(connection=connection, target_metadata=target_metadata,
                      render_as_batch=connection.dialect.name == "sqlite", compare_type=True)
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
