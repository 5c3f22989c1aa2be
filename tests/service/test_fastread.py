"""The status poll's and the plant series' prepared SQL on PostgreSQL (phenomvs.store.fastread): the same answers
as the ORM path on every key, project, role and job, the key's last use recorded as the ORM records it, a
connection killed under the pool replaced, and over HTTP the same JSON (and errors) as the ORM path with no ORM
statement at all."""

from __future__ import annotations

import asyncio
import gc
import time
import uuid
from datetime import datetime, timedelta, timezone

import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict
from sqlalchemy import select, update
from test_access import counted_statements, keys_and_needs, world  # noqa: F401 - world is a fixture

from phenomvs.store import auth
from phenomvs.store import jobs as lifecycle
from phenomvs.store.access import Forbidden, NotFound, get_in_project, key_project_access
from phenomvs.store.db import API_DB_CONCURRENCY, transaction
from phenomvs.store.fastread import (
    APPLICATION_NAME,
    POLLED_SERIES_SHAPES,
    ConnectionPool,
    prepare_polled_statements,
    psycopg_conninfo,
    read_job_status,
)
from phenomvs.store.models import ApiKey, Capture, CaptureSource, Job, JobState, Observation, Plant, Role

API = "/api/v1"


@pytest.fixture
def run():
    """``run(coroutine)``: its result, on one event loop for the whole test (the pool's connections live on it)."""
    loop = asyncio.new_event_loop()
    yield loop.run_until_complete
    loop.close()


@pytest.fixture
def pool(db_url, run):
    conninfo = psycopg_conninfo(db_url)
    if conninfo is None:
        pytest.skip("the fast reads are for PostgreSQL; SQLite takes the ORM path")
    pool = ConnectionPool(conninfo, API_DB_CONCURRENCY)
    yield pool
    run(pool.close())


def add_job(session, project_id: int, **fields) -> int:
    plant = Plant(project_id=project_id, code=uuid.uuid4().hex[:8])
    session.add(plant)
    session.flush()
    capture = Capture(project_id=project_id, plant_id=plant.id, source=CaptureSource.cloud,
                      captured_at=datetime(2026, 5, 1, 9, tzinfo=timezone.utc))
    session.add(capture)
    session.flush()
    job = Job(project_id=project_id, capture_id=capture.id, stages=["reconstruct", "traits"], options={"seed": 3},
              queue="reconstruct",  # as the API sets it: the first stage's
              **fields)
    session.add(job)
    session.flush()
    return job.id


@pytest.fixture
def jobs(world, sessions):  # noqa: F811 - the fixture imported above
    """Jobs of both projects: queued ones (a queue ahead of them), a running and a failed one."""
    with transaction(sessions) as session:
        ids = {"queued": [add_job(session, world["mine"]) for _ in range(3)],
               "running": add_job(session, world["mine"], state=JobState.running, current_stage="traits",
                                  stage_progress={"reconstruct": 100.0, "traits": 40.0}, progress=94.0,
                                  started_at=datetime(2026, 5, 1, 9, 5, tzinfo=timezone.utc),
                                  log=[{"message": f"line {i}"} for i in range(3)]),
               "failed": add_job(session, world["mine"], state=JobState.failed, error={"code": "x", "message": "y"}),
               "other": add_job(session, world["other"])}
    return ids


def orm_status(sessions, key: str, project_id: int, job_id: int, needed: Role):
    """The reference: the ORM's key-and-role query, the job, its queue position."""
    with sessions() as session:
        found = key_project_access(session, key, project_id, needed)
        if found is None:
            return None
        job = get_in_project(session, Job, job_id, found[1].project.id, "job")
        return job, lifecycle.queue_position(session, job)


def outcome(read):
    try:
        found = read()
    except (NotFound, Forbidden) as exc:
        return type(exc).__name__, str(exc)
    if found is None:
        return None
    job, position = found
    return {**{column: getattr(job, column) for column in ("id", "project_id", "state", "stages", "options",
                                                           "current_stage", "stage_progress", "progress", "error",
                                                           "log", "created_at", "started_at", "updated_at")},
            "queue_position": position}


def test_the_fast_poll_agrees_with_the_orm_on_every_key_project_role_and_job(world, jobs, sessions, pool, run):  # noqa: F811
    job_ids = [*jobs["queued"], jobs["running"], jobs["failed"], jobs["other"], 999_999]
    seen = set()
    for key, project_id, needed in keys_and_needs(world):
        for job_id in job_ids:
            expected = outcome(lambda: orm_status(sessions, key, project_id, job_id, needed))
            fast = outcome(lambda: (lambda j: j and (j, j.queue_position))(
                run(read_job_status(pool, key, project_id, job_id, needed))))
            assert fast == expected, (key, project_id, job_id, needed)
            seen.add(expected[0] if isinstance(expected, tuple) else "granted" if expected else None)
    assert seen == {None, "NotFound", "Forbidden", "granted"}  # every outcome came up
    positions = [run(read_job_status(pool, world["viewer"], world["mine"], j)).queue_position for j in jobs["queued"]]
    assert positions == [0, 1, 2]  # the queue ahead of each, counted by the second statement


def test_the_fast_poll_records_the_keys_last_use_as_the_orm_does(world, jobs, sessions, pool, run):  # noqa: F811
    prefix = auth.parse_key(world["viewer"])[0]

    def last_used():
        with sessions() as session:
            return session.scalar(select(ApiKey.last_used_at).where(ApiKey.prefix == prefix))

    long_ago = datetime.now(timezone.utc) - timedelta(minutes=5)
    with transaction(sessions) as session:
        session.execute(update(ApiKey).where(ApiKey.prefix == prefix).values(last_used_at=long_ago))
    assert last_used() == long_ago
    run(read_job_status(pool, world["viewer"], world["mine"], jobs["running"]))
    moved = last_used()
    assert datetime.now(timezone.utc) - moved < timedelta(seconds=30)
    run(read_job_status(pool, world["viewer"], world["mine"], jobs["running"]))
    assert last_used() == moved  # at most once a minute (auth.LAST_USED_RESOLUTION), as check_key


def test_a_pooled_connection_killed_under_the_pool_is_replaced(world, jobs, pool, run, db_url):  # noqa: F811
    read = lambda: run(read_job_status(pool, world["viewer"], world["mine"], jobs["running"]))  # noqa: E731
    assert read().id == jobs["running"]
    with psycopg.connect(psycopg_conninfo(db_url), autocommit=True) as admin:  # as a PostgreSQL restart would
        killed = admin.execute("SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                               "WHERE datname = current_database() AND pid <> pg_backend_pid() "
                               "AND application_name = %s", (APPLICATION_NAME,)).fetchone()[0]
    assert killed >= 1
    assert read().id == jobs["running"]


def pool_connections(db_url: str, expected: int) -> int:
    """The fast reads' connections open on this database, as another connection sees them: ``expected`` once
    it is (a closed connection's backend leaves pg_stat_activity a moment after the client), else the last count."""
    deadline = time.monotonic() + 5
    with psycopg.connect(psycopg_conninfo(db_url), autocommit=True) as admin:
        while True:
            count = admin.execute("SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                                  "AND application_name = %s", (APPLICATION_NAME,)).fetchone()[0]
            if count == expected or time.monotonic() > deadline:
                return count
            time.sleep(0.05)


def test_a_filled_pool_has_every_connection_open_with_the_polled_statements_prepared(world, jobs, pool, run,  # noqa: F811
                                                                                      db_url):
    assert pool_connections(db_url, 0) == 0  # lazy until filled
    assert run(pool.fill(prepare_polled_statements)) == API_DB_CONCURRENCY
    assert run(pool.fill(prepare_polled_statements)) == 0  # full already
    assert pool_connections(db_url, API_DB_CONCURRENCY) == API_DB_CONCURRENCY

    async def every_connection_counts() -> list[int]:
        together = asyncio.Barrier(API_DB_CONCURRENCY)

        async def prepared(connection) -> int:  # held until every connection is taken: each is asked once
            await together.wait()
            return (await (await connection.execute("SELECT count(*) FROM pg_prepared_statements")).fetchone())[0]

        return await asyncio.wait_for(asyncio.gather(*(pool.run(prepared) for _ in range(API_DB_CONCURRENCY))), 10)

    counts = run(every_connection_counts())
    # the status, plant, queue and series statements, and the one asking (psycopg prepares every statement)
    assert counts == [3 + len(POLLED_SERIES_SHAPES) + 1] * API_DB_CONCURRENCY
    # and the prepared statements answer as before
    assert run(read_job_status(pool, world["viewer"], world["mine"], jobs["running"])).id == jobs["running"]
    assert pool_connections(db_url, API_DB_CONCURRENCY) == API_DB_CONCURRENCY  # no connection opened for it


def test_a_served_app_opens_the_polled_connections_at_start_up_and_a_test_app_does_not(settings, db_url,
                                                                                        monkeypatch):
    if psycopg_conninfo(db_url) is None:
        pytest.skip("the fast reads are for PostgreSQL; SQLite takes the ORM path")
    from fastapi.testclient import TestClient

    from phenomvs_api.app import SERVED_ENV, create_app

    monkeypatch.delenv(SERVED_ENV, raising=False)
    with TestClient(create_app(settings)):
        assert pool_connections(db_url, 0) == 0
    monkeypatch.setenv(SERVED_ENV, "1")
    try:
        with TestClient(create_app(settings)):
            assert pool_connections(db_url, API_DB_CONCURRENCY) == API_DB_CONCURRENCY
    finally:
        gc.unfreeze()  # the served start-up froze this test process's objects
    assert pool_connections(db_url, 0) == 0  # closed with the app


def fast_then_orm(client, paths: list[str], headers: dict):
    """``(status, JSON)`` of each GET through the fast reads, checked to run no ORM request and to equal the ORM
    path's answers (the same app with its pool taken away); and the answer to the first path with an unknown key."""
    client.get(paths[0], headers=headers)  # last_used_at written once a minute: not in the compared reads
    with counted_statements(client.app.state.engine) as statements:
        fast = [(r.status_code, r.json()) for r in (client.get(p, headers=headers) for p in paths)]
        unknown = client.get(paths[0], headers={"Authorization": "Bearer pmv_nonsense"})
    # Every request the ORM serves starts by reading the key; the app's own background sweeps (retention,
    # idempotency records) share the engine and may run meanwhile, so only the key reads are counted.
    assert [s for s in statements if "api_keys" in s] == []
    pool, client.app.state.fast_reads = client.app.state.fast_reads, None
    try:
        orm = [(r.status_code, r.json()) for r in (client.get(p, headers=headers) for p in paths)]
    finally:
        client.app.state.fast_reads = pool
    assert fast == orm
    return fast, unknown


def test_over_http_the_poll_runs_no_orm_statement_and_answers_what_the_orm_path_answers(world, jobs, client):  # noqa: F811
    if client.app.state.fast_reads is None:
        pytest.skip("the fast reads are for PostgreSQL; SQLite takes the ORM path")
    headers = {"Authorization": f"Bearer {world['viewer']}"}
    paths = [f"{API}/projects/{world['mine']}/jobs/{j}" for j in (*jobs["queued"], jobs["running"], jobs["failed"])]
    paths += [f"{paths[-2]}?log=1", f"{API}/projects/{world['mine']}/jobs/{jobs['other']}",
              f"{API}/projects/{world['other']}/jobs/{jobs['other']}", f"{API}/projects/{world['mine']}/jobs/0"]
    fast, unknown = fast_then_orm(client, paths, headers)
    assert [status for status, _ in fast] == [200] * 6 + [404, 404, 404]
    assert unknown.status_code == 401 and unknown.json()["error"]["code"] == "unauthorized"
    assert fast[3][1]["log"] == [{"message": f"line {i}"} for i in range(3)]
    assert fast[5][1]["log"] == [{"message": "line 2"}]  # ?log=1


def test_the_fast_reads_are_for_postgresql_on_psycopg_only():
    assert psycopg_conninfo("sqlite:////tmp/x.db") is None
    assert psycopg_conninfo("postgresql+psycopg2://u@h/db") is None
    conninfo = psycopg_conninfo("postgresql+psycopg://u:p%40ss@db.local:5433/lab?sslmode=require"
                                "&options=-c%20statement_timeout%3D5000")
    assert conninfo_to_dict(conninfo) == {"host": "db.local", "port": "5433", "user": "u", "password": "p@ss",
                                          "dbname": "lab", "sslmode": "require", "options": "-c statement_timeout=5000"}
    # the pool's connections keep the URL's options and add their own
    assert conninfo_to_dict(ConnectionPool(conninfo, 1)._conninfo)["options"] == (
        "-c statement_timeout=5000 -c synchronous_commit=off")


@pytest.fixture
def plants(world, sessions):  # noqa: F811 - the fixture imported above
    """A plant of each project with two traits over three days (one value from a job, a per-leaf list)."""
    start = datetime(2026, 5, 1, 9, 30, 15, 250_000, tzinfo=timezone.utc)
    ids = {}
    with transaction(sessions) as session:
        for name in ("mine", "other"):
            plant = Plant(project_id=world[name], code=f'{name} "1-1"')  # a code JSON must escape
            session.add(plant)
            session.flush()
            for day in range(3):
                capture = Capture(project_id=world[name], plant_id=plant.id, source=CaptureSource.cloud,
                                  captured_at=start + timedelta(days=day))
                session.add(capture)
                session.flush()
                values = [("plant_height", 0, 0.1 + 0.01 * day), ("leaves.length", 0, 0.05), ("leaves.length", 1, 0.07)]
                session.add_all(Observation(project_id=world[name], plant_id=plant.id, capture_id=capture.id,
                                            captured_at=capture.captured_at, trait=trait, element=element,
                                            value=value, unit="m") for trait, element, value in values)
            ids[name] = plant.id
    return ids


def test_over_http_a_plant_series_runs_no_orm_statement_and_answers_what_the_orm_path_answers(world, plants,  # noqa: F811
                                                                                               client):
    if client.app.state.fast_reads is None:
        pytest.skip("the fast reads are for PostgreSQL; SQLite takes the ORM path")
    headers = {"Authorization": f"Bearer {world['viewer']}"}
    mine = f"{API}/projects/{world['mine']}/plants/{plants['mine']}/series"
    paths = [mine, f"{mine}?trait=plant_height", f"{mine}?trait=plant_height&trait=leaves.length",
             f"{mine}?from=2026-05-02T00:00:00Z", f"{mine}?to=2026-05-02T12:00:00%2B02:00&trait=leaves.length",
             f"{mine}?from=2026-05-03T00:00:00Z&to=2026-05-01T00:00:00Z",  # 422: from after to
             f"{API}/projects/{world['mine']}/plants/{plants['other']}/series",  # another project's plant: 404
             f"{API}/projects/{world['other']}/plants/{plants['other']}/series",  # not a member: 404
             f"{API}/projects/{world['mine']}/plants/0/series"]
    fast, unknown = fast_then_orm(client, paths, headers)
    assert [status for status, _ in fast] == [200] * 5 + [422, 404, 404, 404]
    assert unknown.status_code == 401
    every, height, both, late, early_leaves = (body for _, body in fast[:5])
    assert [len(b["series"]) for b in (every, height, both, late, early_leaves)] == [3, 1, 3, 3, 2]
    assert height["series"][0]["plant_code"] == 'mine "1-1"'
    assert [p["captured_at"] for p in height["series"][0]["points"]] == [
        "2026-05-01T09:30:15.25Z", "2026-05-02T09:30:15.25Z", "2026-05-03T09:30:15.25Z"]
    assert [len(s["points"]) for s in late["series"]] == [2, 2, 2]
    # a trait this project never measured and TRAITS.md does not know: the ORM path's 422, not an empty series
    typo = client.get(f"{mine}?trait=plant_hieght", headers=headers)
    assert typo.status_code == 422 and "unknown trait" in typo.json()["error"]["message"]
