"""Alembic migrations on SQLite and Postgres: up to head, down to base, up again; the migrated schema
is the models' metadata (nothing autogenerate would add or drop)."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from conftest import create_postgres_database, drop_postgres_database, skip_or_fail_without_postgres
from phenomvs.store import migrate
from phenomvs.store.db import make_engine

METADATA = migrate.load_models()  # models and growth_models ...: every table the migrations make


@pytest.fixture(params=["sqlite", "postgres"])
def empty_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'm.db'}"
        return
    skip_or_fail_without_postgres()
    name, url = create_postgres_database("phenomvs_migrate")
    try:
        yield url
    finally:
        drop_postgres_database(name)


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def _differences(url: str) -> list:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True,
                                                                   "compare_server_default": True})
            return compare_metadata(context, METADATA)
    finally:
        engine.dispose()


def test_upgrade_downgrade_upgrade_and_schema_matches_models(empty_url):
    migrate.upgrade(empty_url)
    assert migrate.current(empty_url) is not None
    assert _tables(empty_url) == set(METADATA.tables)
    assert _differences(empty_url) == []

    migrate.downgrade(empty_url, "base")
    assert migrate.current(empty_url) is None
    assert _tables(empty_url) == set()

    migrate.upgrade(empty_url)
    assert _tables(empty_url) == set(METADATA.tables)
    assert _differences(empty_url) == []


def test_upgrade_twice_is_a_no_op(empty_url):
    migrate.upgrade(empty_url)
    head = migrate.current(empty_url)
    migrate.upgrade(empty_url)
    assert migrate.current(empty_url) == head
