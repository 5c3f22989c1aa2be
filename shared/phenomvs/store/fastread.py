"""The reads dashboards poll, a job's status and trait series, in prepared SQL on PostgreSQL.

Through the ORM a status poll cost about 7 ms of one of this machine's two cores: a statement for the key,
its user, the project and the role (2.7 ms in SQLAlchemy for what psycopg runs prepared in 0.1 ms), one for
the job, one for its queue position, and per session a pre-ping, a BEGIN and a ROLLBACK, each a round trip
to a PostgreSQL process that under load waits for a core of its own. Here the key, the role and the job (or
the plant of a series) come in one statement, and a second counts the queue ahead of a queued job or builds
the series (:func:`phenomvs.store.series.postgres_series_statement`, compiled once per shape), on an autocommit
connection of a small pool of this module's, which psycopg prepares once per connection; asynchronously, on
the API's event loop.

The rules are :mod:`phenomvs.store.access`'s and :mod:`phenomvs.store.auth`'s, called here on the row, not
written again: an unknown, revoked or malformed key gives None; no such project, or not a member, NotFound;
a role too low, Forbidden; a job or plant of another project, NotFound; the key's ``last_used_at`` moves on as
:func:`~phenomvs.store.auth.check_key` moves it. SQLite keeps the ORM path; ``tests/service/test_fastread.py``
checks that both give the same answers.
"""

from __future__ import annotations

import functools
from collections.abc import Awaitable, Callable
from dataclasses import replace
from types import SimpleNamespace
from typing import TypeVar

import psycopg
from psycopg import pq
from psycopg.conninfo import conninfo_to_dict, make_conninfo
from sqlalchemy.dialects.postgresql.psycopg import dialect as psycopg_dialect
from sqlalchemy.engine import URL, make_url

from phenomvs.store import auth
from phenomvs.store.access import NotFound, check_role
from phenomvs.store.jobs import waiting_queue
from phenomvs.store.models import JobState, Role
from phenomvs.store.series import (
    MAX_ROWS,
    SeriesQuery,
    postgres_series_statement,
    series_document,
    series_parameters,
    series_shape,
    series_texts,
)

#: The job's columns a status answer needs, in the order of the statement's output.
JOB_COLUMNS = ("id", "project_id", "capture_id", "state", "stages", "options", "current_stage", "stage_progress",
               "stage_seconds", "queue", "progress", "attempts", "cancel_requested", "error", "log", "created_by",
               "created_at", "started_at", "finished_at", "updated_at")


def _access_sql(columns: str = "", target: str = "") -> str:
    """The key, its user's superuser flag, the project and the role, with ``columns`` of a ``target`` join."""
    return f"""
SELECT k.id, k.key_hash, k.revoked_at, k.last_used_at, u.is_superuser, p.id, m.role{columns}
FROM api_keys k
JOIN users u ON u.id = k.user_id
LEFT JOIN projects p ON p.id = %(project_id)s
LEFT JOIN memberships m ON m.project_id = p.id AND m.user_id = k.user_id
{target}
WHERE k.prefix = %(prefix)s
"""


_STATUS = _access_sql("".join(f", j.{c}" for c in JOB_COLUMNS),
                      "LEFT JOIN jobs j ON j.id = %(object_id)s AND j.project_id = p.id")
_PLANT = _access_sql(", pl.id", "LEFT JOIN plants pl ON pl.id = %(object_id)s AND pl.project_id = p.id")
_ACCESS_COLUMNS = 7
_QUEUE_AHEAD = "SELECT count(*) FROM jobs WHERE state = %s AND queue = %s AND id < %s"
# The key's last use, written once a minute: by the first poll that finds it due, none of the others. Under
# 200 clients of one key every poll of that moment found it due; each UPDATE waited for the row lock of the one
# before and for its commit's flush, and the whole service stalled for 100-250 ms (the load test's p99). So
# the row is skipped when locked, left alone when another poll moved it on first, and the commit does not wait
# for the flush (synchronous_commit off on these connections: a crash may lose a last-use time, nothing else).
_TOUCH_KEY = """
UPDATE api_keys SET last_used_at = %(now)s
WHERE id = (SELECT id FROM api_keys WHERE id = %(id)s AND (last_used_at IS NULL OR last_used_at < %(due)s)
            FOR UPDATE SKIP LOCKED)
"""
T = TypeVar("T")
#: How the pool's connections show in PostgreSQL's pg_stat_activity.
APPLICATION_NAME = "phenomvs fast reads"


def psycopg_conninfo(url: str | URL) -> str | None:
    """The libpq connection string of a SQLAlchemy URL on psycopg (``postgresql+psycopg://…``), else None."""
    url = make_url(url)
    if url.get_backend_name() != "postgresql" or url.get_driver_name() != "psycopg":
        return None
    query = {name: value[-1] if isinstance(value, tuple) else value for name, value in url.query.items()}
    parts = {"host": url.host, "port": url.port, "user": url.username, "password": url.password,
             "dbname": url.database, **query}
    return make_conninfo("", **{name: value for name, value in parts.items() if value is not None})


class ConnectionPool:
    """At most ``size`` idle autocommit asynchronous psycopg connections, one per read at a time, for the
    reads of one event loop (an API process's): the reads run on the loop itself, no worker thread.

    Run in worker threads, a status poll cost the API process 1.6-1.9 ms of CPU one at a time, on the loop
    (the database's waits awaited) 1.3-1.4 ms; under the load test the threads' hand-offs and the GIL between
    them and the loop also held polls up behind one another.

    A connection on which a statement failed is closed, not kept; when one taken from the pool turns out dead
    (PostgreSQL was restarted) the work runs once more on a fresh one: what SQLAlchemy's pre-ping buys the
    ORM's sessions at the price of a round trip every time.
    """

    def __init__(self, conninfo: str, size: int) -> None:
        # The only write (_TOUCH_KEY) need not wait for its flush; any options of the URL's are kept.
        options = " ".join(filter(None, (conninfo_to_dict(conninfo).get("options"), "-c synchronous_commit=off")))
        self._conninfo, self._size = make_conninfo(conninfo, options=options), size
        self._idle: list[psycopg.AsyncConnection] = []  # the last one given back is the next one taken
        self._closed = False

    async def _connect(self) -> psycopg.AsyncConnection:
        # prepare_threshold=0: every statement is prepared on its first run on a connection.
        return await psycopg.AsyncConnection.connect(self._conninfo, autocommit=True, prepare_threshold=0,
                                                     application_name=APPLICATION_NAME)

    async def run(self, work: Callable[[psycopg.AsyncConnection], Awaitable[T]]) -> T:
        """``await work(connection)`` on a pooled connection; again on a fresh one if the pooled one was dead."""
        for attempt in (1, 2):
            pooled = bool(self._idle)
            connection = self._idle.pop() if pooled else await self._connect()
            try:
                result = await work(connection)
            except psycopg.OperationalError:
                await connection.close()
                if not pooled or attempt == 2:  # a fresh connection failed: the database itself is the trouble
                    raise
                await self._drain()  # PostgreSQL restarted: the other idle connections are as dead
                continue
            except psycopg.Error:
                await connection.close()
                raise
            finally:
                # Also after NotFound and the like: the connection is fine. One whose read was cancelled
                # mid-statement (the client went away) is not idle, and _give_back closes it.
                if not connection.closed:
                    await self._give_back(connection)
            return result
        raise AssertionError("unreachable")

    async def fill(self, prepare: Callable[[psycopg.AsyncConnection], Awaitable[None]]) -> int:
        """Open the pool's connections now, each handed to ``prepare`` (which runs the statements it will
        serve, so that psycopg prepares them), rather than at the first requests; the number opened.

        Lazily, the first burst of requests paid for it: each of the first ``size`` concurrent reads of a
        process opened a connection (a PostgreSQL backend started, authenticated and set up: 20-50 ms under
        load) and prepared its statements, and the polls queued behind them.
        """
        opened = []
        try:
            while len(opened) + len(self._idle) < self._size:
                connection = await self._connect()
                opened.append(connection)
                await prepare(connection)
        finally:
            for connection in opened:
                await self._give_back(connection)
        return len(opened)

    async def _give_back(self, connection: psycopg.AsyncConnection) -> None:
        if (not self._closed and len(self._idle) < self._size and not connection.closed
                and connection.info.transaction_status == pq.TransactionStatus.IDLE):
            self._idle.append(connection)
        else:
            await connection.close()

    async def _drain(self) -> None:
        """Close every idle connection."""
        while self._idle:
            await self._idle.pop().close()

    async def close(self) -> None:
        self._closed = True
        await self._drain()


async def _checked(connection: psycopg.AsyncConnection, statement: str, key: str, project_id: int,
                   object_id: int | None, needed: Role) -> tuple | None:
    """The row of ``statement`` (an :func:`_access_sql`) past the key and role checks: its target's columns.

    None for a key that is not a live key; NotFound or Forbidden as :func:`phenomvs.store.access.grant`.
    """
    parts = auth.parse_key(key)
    if parts is None:
        return None
    prefix, secret = parts
    row = await (await connection.execute(statement, {"prefix": prefix, "project_id": project_id,
                                                      "object_id": object_id})).fetchone()
    if row is None:
        return None
    key_id, key_hash, revoked_at, last_used_at, is_superuser, found_project, role = row[:_ACCESS_COLUMNS]
    key_row = SimpleNamespace(key_hash=key_hash, revoked_at=revoked_at, last_used_at=last_used_at)
    if auth.check_key(key_row, secret) is None:
        return None
    if key_row.last_used_at is not last_used_at:  # check_key moved it on
        await connection.execute(_TOUCH_KEY, {"now": key_row.last_used_at, "id": key_id,
                                              "due": key_row.last_used_at - auth.LAST_USED_RESOLUTION})
    if is_superuser:
        role = Role.admin
    elif role is not None:
        role = Role(role)
    check_role(found_project is not None, role, project_id, needed)
    return row[_ACCESS_COLUMNS:]


async def read_job_status(pool: ConnectionPool, key: str, project_id: int, job_id: int,
                          needed: Role = Role.viewer) -> SimpleNamespace | None:
    """The job ``job_id`` of the project, for the caller of the API key string ``key``: an object with the
    attributes of :class:`~phenomvs.store.models.Job` named in :data:`JOB_COLUMNS` and ``queue_position``
    (as :func:`phenomvs.store.jobs.queue_position`).

    None when the key is not a live key; NotFound or Forbidden as :func:`phenomvs.store.access.key_project_access`
    and :func:`~phenomvs.store.access.get_in_project` raise them.
    """
    async def work(connection: psycopg.AsyncConnection) -> SimpleNamespace | None:
        columns = await _checked(connection, _STATUS, key, project_id, job_id, needed)
        if columns is None:
            return None
        job = SimpleNamespace(**dict(zip(JOB_COLUMNS, columns)), queue_position=None)
        if job.id is None:
            raise NotFound(f"job {job_id} not found in project {project_id}")
        job.state = JobState(job.state)
        if job.state == JobState.queued:
            ahead = await connection.execute(_QUEUE_AHEAD, (JobState.queued.value, waiting_queue(job), job.id))
            job.queue_position = (await ahead.fetchone())[0]
        return job

    return await pool.run(work)


#: The series shapes (:func:`~phenomvs.store.series.series_shape`) a dashboard polls: one plant, with and
#: without a trait filter, over all its dates.
POLLED_SERIES_SHAPES = ((True, False, False, False), (True, True, False, False))


async def prepare_polled_statements(connection: psycopg.AsyncConnection) -> None:
    """Run each statement of the polled reads once on ``connection`` with values that match no row: psycopg
    prepares them there (``prepare_threshold=0``), so a poll's first run on it costs no planning."""
    nothing = {"prefix": "", "project_id": 0, "object_id": 0}
    await connection.execute(_STATUS, nothing)
    await connection.execute(_PLANT, nothing)
    await connection.execute(_QUEUE_AHEAD, (JobState.queued.value, "", 0))
    for shape in POLLED_SERIES_SHAPES:
        sql, constants = _series_sql(shape)
        parameters = series_parameters(SeriesQuery(0, plant_ids=(0,), traits=("",) if shape[1] else None))
        await connection.execute(sql, {**constants, **parameters})


@functools.lru_cache(maxsize=16)
def _series_sql(shape: tuple[bool, bool, bool, bool]) -> tuple[str, dict]:
    """:func:`~phenomvs.store.series.postgres_series_statement` of ``shape`` as psycopg's SQL text, and the
    values of its constant parameters (the query's own are :func:`~phenomvs.store.series.series_parameters`)."""
    compiled = postgres_series_statement(*shape).compile(dialect=psycopg_dialect())
    return str(compiled), dict(compiled.params)


async def read_plant_series(pool: ConnectionPool, key: str, project_id: int, plant_id: int,
                            query: SeriesQuery | None = None, needed: Role = Role.viewer,
                            max_rows: int = MAX_ROWS) -> bytes | None:
    """The JSON document of :func:`phenomvs.store.series.series_json` for the plant ``plant_id`` of the project
    (``query``'s traits and times; its project and plants are these), for the caller of ``key``.

    None when the key is not a live key; NotFound or Forbidden as the ORM path raises them.
    """
    query = replace(query or SeriesQuery(project_id), project_id=project_id, plant_ids=(plant_id,))

    async def work(connection: psycopg.AsyncConnection) -> bytes | None:
        columns = await _checked(connection, _PLANT, key, project_id, plant_id, needed)
        if columns is None:
            return None
        if columns[0] is None:
            raise NotFound(f"plant {plant_id} not found in project {project_id}")
        parameters = series_parameters(query)  # after the checks, as the ORM path: a bad range is refused after a bad key
        sql, constants = _series_sql(series_shape(query))
        rows = await (await connection.execute(sql, {**constants, **parameters})).fetchall()
        return series_document(project_id, series_texts(rows, max_rows))

    return await pool.run(work)
