"""Fixtures of the reliability suite: a fresh database on the real Postgres (127.0.0.1:5432, user ``root``)
migrated by Alembic, the app with small caps on a temporary storage directory, and counts of everything
stored (rows of every table, files under the storage root) to prove a refused request left nothing.

Where no Postgres answers the tests skip with the reason, unless ``PHENOMVS_REQUIRE_SERVICES=1`` (CI).
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest
from sqlalchemy import func, select

from isolation import database_name
from phenomvs.store import auth, migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.settings import ServiceSettings
from reliability.corpus import CAPS

PG = {"host": os.environ.get("PHENOMVS_TEST_PG_HOST", "127.0.0.1"), "port": 5432, "user": "root"}
REQUIRE_SERVICES = os.environ.get("PHENOMVS_REQUIRE_SERVICES") == "1"


def _admin_conninfo() -> str:
    return f"host={PG['host']} port={PG['port']} user={PG['user']} dbname=postgres connect_timeout=3"


def need_postgres() -> None:
    import psycopg

    try:
        with psycopg.connect(_admin_conninfo()):
            return
    except Exception as exc:  # noqa: BLE001 - any failure to connect
        reason = f"no Postgres on {PG['host']}:{PG['port']} as {PG['user']} ({' '.join(str(exc).split())[:120]})"
    if REQUIRE_SERVICES:
        pytest.fail(f"PHENOMVS_REQUIRE_SERVICES=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def pg_url():
    """A fresh Postgres database migrated to head, for one test module; dropped after it."""
    import psycopg

    need_postgres()
    name = database_name("phenomvs_rel")
    with psycopg.connect(_admin_conninfo(), autocommit=True) as connection:
        connection.execute(f'CREATE DATABASE "{name}"')
    url = f"postgresql+psycopg://{PG['user']}@{PG['host']}:{PG['port']}/{name}"
    try:
        migrate.upgrade(url)
        yield url
    finally:
        with psycopg.connect(_admin_conninfo(), autocommit=True) as connection:
            connection.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def small_settings(state: Path, database_url: str, broker_url: str | None = None) -> ServiceSettings:
    return ServiceSettings(state_dir=state, database_url=database_url,
                           broker_url=broker_url or f"sqla+sqlite:///{state}/broker.db",
                           storage_dir=state / "storage", **CAPS)


@dataclass
class Key:
    user_id: int
    secret: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.secret}"}


def admin_key(database_url: str) -> Key:
    engine = make_engine(database_url)
    try:
        with transaction(session_factory(engine)) as session:
            secret = auth.ensure_admin(session) or auth.create_key(session, auth.create_user(
                session, f"admin-{uuid.uuid4().hex[:6]}")).secret
            return Key(auth.authenticate(session, secret).user_id, secret)
    finally:
        engine.dispose()


def row_counts(database_url: str) -> dict[str, int]:
    """Rows of every table of the models (the whole database as the service sees it)."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            return {t.name: connection.scalar(select(func.count()).select_from(t))
                    for t in migrate.load_models().sorted_tables}
    finally:
        engine.dispose()


def stored_files(root: Path) -> list[str]:
    """Every file under the storage root, staging and temporary names included (relative POSIX paths)."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) if root.exists() else []
