"""Fixtures of the service tests: real databases (SQLite and Postgres) migrated with Alembic, the app on a
temporary storage directory, an admin key and helpers for users, keys and roles.

Postgres: a fresh database per test session (per xdist worker: its name carries the worker id, see
``tests/isolation.py``) on 127.0.0.1:5432 (user ``root``, trust auth), dropped at the end. Where no Postgres
answers, its tests are skipped with the reason, unless ``PHENOMVS_REQUIRE_SERVICES=1`` (CI), which makes them
fail instead.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from isolation import database_name
from phenomvs.cloud.io import write_cloud
from phenomvs.store import auth, migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Artifact, Capture, CaptureKind, CaptureSource, Job, Membership, Plant, Project, Role
from phenomvs.store.settings import MiB, ServiceSettings
from phenomvs.store.storage import open_storage

PG_HOST, PG_PORT, PG_USER = os.environ.get("PHENOMVS_TEST_PG_HOST", "127.0.0.1"), 5432, "root"
REQUIRE_SERVICES = os.environ.get("PHENOMVS_REQUIRE_SERVICES") == "1"


def postgres_admin_conninfo() -> str:
    return f"host={PG_HOST} port={PG_PORT} user={PG_USER} dbname=postgres connect_timeout=3"


def postgres_available() -> str | None:
    """None when Postgres answers, else why not."""
    import psycopg

    try:
        with psycopg.connect(postgres_admin_conninfo()):
            return None
    except Exception as exc:  # noqa: BLE001 - any failure to connect
        return f"no Postgres on {PG_HOST}:{PG_PORT} as {PG_USER} ({' '.join(str(exc).split())[:120]})"


def skip_or_fail_without_postgres() -> None:
    reason = postgres_available()
    if reason is None:
        return
    if REQUIRE_SERVICES:
        pytest.fail(f"PHENOMVS_REQUIRE_SERVICES=1 but {reason}")
    pytest.skip(reason)


def create_postgres_database(prefix: str = "phenomvs_test") -> tuple[str, str]:
    """A fresh empty database of this worker: (name, SQLAlchemy URL)."""
    import psycopg

    name = database_name(prefix)
    with psycopg.connect(postgres_admin_conninfo(), autocommit=True) as connection:
        connection.execute(f'CREATE DATABASE "{name}"')
    return name, f"postgresql+psycopg://{PG_USER}@{PG_HOST}:{PG_PORT}/{name}"


def drop_postgres_database(name: str) -> None:
    import psycopg

    with psycopg.connect(postgres_admin_conninfo(), autocommit=True) as connection:
        connection.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def _migrated_databases():
    """Each backend's database, made and migrated when a test first asks for it, then kept for the session
    (``{backend: url}``); the Postgres one is dropped at the end."""
    databases: dict[str, str] = {}
    made: list[str] = []
    yield databases, made
    for name in made:
        drop_postgres_database(name)


@pytest.fixture(params=["sqlite", "postgres"])
def migrated_url(request, _migrated_databases, tmp_path_factory):
    """A database migrated to head by Alembic, one per backend for the whole session.

    Function-scoped over a session cache rather than a session-scoped parametrized fixture: with the latter
    pytest sets the database up again each time the backend changes between tests, which under xdist's
    ``--dist loadfile`` is twice a module (0.4-1 s a migration)."""
    databases, made = _migrated_databases
    if request.param not in databases:
        if request.param == "sqlite":
            url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'phenomvs.db'}"
        else:
            skip_or_fail_without_postgres()
            name, url = create_postgres_database()
            made.append(name)
        migrate.upgrade(url)
        databases[request.param] = url
    return databases[request.param]


@pytest.fixture(scope="session")
def _engines():
    engines = {}
    yield engines
    for engine in engines.values():
        engine.dispose()


#: Every sequence owned by a column of the named tables (serial or identity), set back to its start: what
#: ``TRUNCATE ... RESTART IDENTITY`` does to them.
_RESTART_OWNED_SEQUENCES = text(
    "SELECT setval(seq.oid, pg_sequence.seqstart, false) FROM pg_class seq"
    " JOIN pg_sequence ON pg_sequence.seqrelid = seq.oid"
    " JOIN pg_depend dep ON dep.objid = seq.oid AND dep.classid = 'pg_class'::regclass AND dep.deptype IN ('a', 'i')"
    " JOIN pg_class tab ON tab.oid = dep.refobjid"
    " WHERE seq.relkind = 'S' AND tab.relname = ANY(:tables)")


@pytest.fixture
def db_url(migrated_url, _engines):
    """The backend's database, emptied before the test (faster than migrating per test)."""
    engine = _engines.get(migrated_url) or _engines.setdefault(migrated_url, make_engine(migrated_url))
    with engine.begin() as connection:
        tables = [t.name for t in reversed(migrate.load_models().sorted_tables)]
        # DELETE, dependents first (every foreign key cascades anyway), on both backends. Not Postgres's
        # TRUNCATE: it gives each table a new file and syncs it, 0.55 s a test on the 20 (nearly empty)
        # tables, against 10 ms for the DELETEs; its RESTART IDENTITY is the setval below.
        for table in tables:
            connection.execute(text(f"DELETE FROM {table}"))
        if engine.dialect.name == "postgresql":
            connection.execute(_RESTART_OWNED_SEQUENCES, {"tables": tables})
        elif engine.dialect.has_table(connection, "sqlite_sequence"):
            connection.execute(text("DELETE FROM sqlite_sequence"))
    return migrated_url


@pytest.fixture
def sessions(db_url, _engines):
    return session_factory(_engines[db_url])


@pytest.fixture
def settings(tmp_path: Path, db_url: str) -> ServiceSettings:
    """Small caps so the oversize and bomb tests need only small inputs."""
    # The embedded broker (kombu's SQLAlchemy transport on SQLite) unless PHENOMVS_TEST_BROKER_URL names another.
    broker = os.environ.get("PHENOMVS_TEST_BROKER_URL") or f"sqla+sqlite:///{tmp_path}/broker.db"
    return ServiceSettings(state_dir=tmp_path, database_url=db_url, broker_url=broker,
                           storage_dir=tmp_path / "storage", max_upload_bytes=4 * MiB, max_image_pixels=2_000_000,
                           max_images=40, max_zip_entries=12, max_zip_ratio=50,
                           webhook_allow_private=True)  # the tests' webhook receivers listen on loopback


@pytest.fixture
def app(settings):
    from phenomvs_api.app import create_app

    return create_app(settings)


@pytest.fixture
def client(app):
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


@dataclass
class Account:
    user_id: int
    key: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}


class Accounts:
    """Users with keys and roles, made straight in the database (the API's own user routes are tested apart)."""

    def __init__(self, sessions) -> None:
        self.sessions = sessions
        with transaction(sessions) as session:
            key = auth.ensure_admin(session)
            admin = auth.authenticate(session, key).user_id
        self.admin = Account(admin, key)

    def user(self, name: str | None = None, *, project_id: int | None = None, role: Role | str | None = None) -> Account:
        with transaction(self.sessions) as session:
            user = auth.create_user(session, name or f"user-{uuid.uuid4().hex[:8]}")
            key = auth.create_key(session, user).secret
            if project_id is not None and role is not None:
                session.add(Membership(user_id=user.id, project_id=project_id, role=Role(role)))
            return Account(user.id, key)


@pytest.fixture
def accounts(sessions) -> Accounts:
    return Accounts(sessions)


def stored_files(settings: ServiceSettings) -> list[str]:
    """Every file under the storage root, staging included (relative POSIX paths)."""
    root = settings.storage_dir
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) if root.exists() else []


def cloud_job(settings: ServiceSettings, cloud, stages=("traits",), options=None, kind=CaptureKind.plant,
              storage=None) -> int:
    """A project, plant, capture with uploaded cloud(s), and a queued job on it; returns the job id.

    ``cloud`` is one cloud, or a list of them (a fruit's two captures); the files go to ``storage``
    (default: the one ``settings`` name, a local folder or an S3 bucket).
    """
    storage = storage or open_storage(settings)
    sessions = session_factory(make_engine(settings.database_url))
    with transaction(sessions) as session:
        project = Project(name=f"season-{uuid.uuid4().hex[:6]}")
        session.add(project)
        session.flush()
        plant = Plant(project_id=project.id, code="10-53", row=10, column=53)
        session.add(plant)
        session.flush()
        capture = Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.cloud, kind=kind,
                          captured_at=datetime(2026, 5, 1, 9, tzinfo=timezone.utc))
        session.add(capture)
        session.flush()
        for index, one in enumerate(cloud if isinstance(cloud, list) else [cloud]):
            name = f"cloud_{index}.ply"
            key = f"projects/{project.id}/captures/{capture.id}/cloud/{name}"
            stored = storage.put_file(key, write_cloud(settings.storage_dir / name, one))
            session.add(Artifact(project_id=project.id, capture_id=capture.id, kind="cloud", name=name, path=key,
                                 media_type="application/octet-stream", size=stored.size, sha256=stored.sha256))
            session.flush()
        job = Job(project_id=project.id, capture_id=capture.id, stages=list(stages), options=options or {})
        session.add(job)
        session.flush()
        return job.id
