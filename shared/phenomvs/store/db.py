"""Engines and sessions for the service's database (SQLite alone, Postgres in production)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

#: Connections an engine keeps, and the extra ones it may open under load (SQLAlchemy's QueuePool).
POOL_SIZE, POOL_OVERFLOW = 8, 24
#: Requests the API lets hold a database session at once: below the pool's capacity (32), so a request thread
#: never waits for a connection (at 200 concurrent clients the default pool of 15 deadlocked the threadpool:
#: threads blocked on the pool while the connections' owners waited for a thread to finish), and below
#: AnyIO's 40 worker threads. The rest wait on the event loop, which costs nothing. No larger than the
#: connections kept (POOL_SIZE): past it every request opened and closed a Postgres connection of the overflow,
#: and 24 threads of one process fought for the GIL; at 8 the 200-client load test's median fell from 31 to
#: 12 ms (docs/benchmarks.md). Uploads hold no session while their bodies stream, so 8 are not tied up by them.
API_DB_CONCURRENCY = 8


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets foreign keys on, WAL and a busy timeout (API and worker share it)."""
    if url.startswith("sqlite"):
        database = url.split("///", 1)[-1]
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False}, pool_size=POOL_SIZE,
                               max_overflow=POOL_OVERFLOW)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection, _record):  # noqa: ANN001 - DB-API objects
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA busy_timeout=30000")
            cursor.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=POOL_SIZE, max_overflow=POOL_OVERFLOW)


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose work is committed at the end of the block, or rolled back on an exception."""
    with factory() as session, session.begin():
        yield session
