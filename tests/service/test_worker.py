"""The worker side of the service: a job's life in the database, a stage run in process, and real
Celery workers on Redis and Postgres, one of them killed with SIGKILL in the middle of a stage."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
from sqlalchemy import func, select

from conftest import cloud_job
from isolation import database_name, redis_url
from phenomvs.store import jobs
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import (
    Artifact,
    Base,
    CaptureKind,
    Job,
    JobState,
    Observation,
)
from phenomvs.store.runner import Runner
from phenomvs.store.settings import ServiceSettings
from phenomvs.synth import make_twin

POSTGRES = "postgresql+psycopg://root@127.0.0.1:5432"
REDIS = redis_url("worker")  # this worker's own Redis database: flushed before and after each test


def _settings(tmp: Path, database_url: str, broker_url: str | None = None) -> ServiceSettings:
    return ServiceSettings(state_dir=tmp, database_url=database_url,
                           broker_url=broker_url or f"sqla+sqlite:///{tmp / 'broker.db'}",
                           storage_dir=tmp / "storage")


def _schema(url: str) -> None:
    """Tables for these tests. (The service itself is migrated with Alembic; see test_migrations.)"""
    Base.metadata.create_all(make_engine(url))


def _job(settings: ServiceSettings, job_id: int) -> Job:
    with session_factory(make_engine(settings.database_url))() as session:
        return session.get(Job, job_id)


def _observations(settings: ServiceSettings, job_id: int) -> list[tuple[str, int]]:
    with session_factory(make_engine(settings.database_url))() as session:
        job = session.get(Job, job_id)
        return session.execute(select(Observation.trait, Observation.element)
                               .where(Observation.capture_id == job.capture_id)).all()


@pytest.fixture(scope="module")
def twin():
    return make_twin(stage=3, seed=5, n_points=60_000)


# ------------------------------------------------------------------ lifecycle


def test_claim_is_idempotent_and_takes_over_only_from_a_dead_worker(tmp_path, twin):
    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    job_id = cloud_job(settings, twin.cloud, stages=("traits",))
    sessions = session_factory(make_engine(settings.database_url))
    now = datetime.now(timezone.utc)
    with transaction(sessions) as session:
        assert jobs.claim_stage(session, job_id, "fruit", "w1", now) is jobs.Claim.stale  # not one of its stages
        assert jobs.claim_stage(session, job_id, "traits", "w1", now) is jobs.Claim.run
    with transaction(sessions) as session:
        # a duplicate message while w1 is alive is left to w1
        assert jobs.claim_stage(session, job_id, "traits", "w2", now + timedelta(seconds=5)) is jobs.Claim.busy
    with transaction(sessions) as session:
        # w1 went silent: w2 takes over, the attempt is counted
        later = now + timedelta(seconds=jobs.STALE_AFTER_S + 1)
        assert jobs.claim_stage(session, job_id, "traits", "w2", later) is jobs.Claim.run
        job = session.get(Job, job_id)
        assert (job.worker, job.attempts, job.state) == ("w2", 2, JobState.running)
        jobs.set_progress(job, "traits", 0.5)
        jobs.set_progress(job, "traits", 0.2)  # never goes back
        assert job.stage_progress["traits"] == 50.0 and job.progress == 50.0
        job.cancel_requested = True
    with transaction(sessions) as session:
        assert jobs.claim_stage(session, job_id, "traits", "w3", later) is jobs.Claim.busy
    with transaction(sessions) as session:
        assert jobs.beat(session, job_id, "w2", "traits", 0.6) is True  # the running worker learns of the cancel


def test_orphans_are_running_jobs_with_stale_heartbeat_or_queued_on_an_empty_queue(tmp_path, twin):
    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    running, queued = (cloud_job(settings, twin.cloud) for _ in range(2))
    sessions = session_factory(make_engine(settings.database_url))
    now = datetime.now(timezone.utc)
    with transaction(sessions) as session:
        jobs.claim_stage(session, running, "traits", "w1", now)
    with sessions() as session:
        assert jobs.orphaned_jobs(session, set(), now + timedelta(seconds=1)) == []
        assert jobs.orphaned_jobs(session, set(), now + timedelta(seconds=jobs.STALE_AFTER_S + 1)) == [
            (running, "traits")]
        assert jobs.orphaned_jobs(session, {"traits"}, now + timedelta(seconds=120)) == [
            (running, "traits"), (queued, "traits")]


def test_observation_rows_cover_scalars_lists_and_leaves():
    result = {"plant_height": 0.8, "node_number": 3, "internode_lengths": [0.05, 0.06], "plant_width": None,
              "leaves": [{"id": 1, "length": 0.3, "area": 0.02, "width": None}], "fruits": []}
    rows = jobs.observation_rows(result)
    assert ("plant_height", 0, 0.8, "m") in rows and ("node_number", 0, 3.0, "count") in rows
    assert ("internode_lengths", 1, 0.06, "m") in rows
    assert ("leaves.length", 0, 0.3, "m") in rows and ("leaves.area", 0, 0.02, "m²") in rows
    assert not any(trait in ("plant_width", "leaves.width") for trait, *_ in rows)


# ------------------------------------------------------------------ one stage, in process


def test_traits_stage_stores_artifacts_and_observations_and_a_rerun_replaces_them(tmp_path, twin):
    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    job_id = cloud_job(settings, twin.cloud, options={"traits": {"organs": False}})
    runner = Runner(settings, worker="test")
    outcome = runner.run(job_id, "traits")
    job = _job(settings, job_id)
    assert outcome.claim is jobs.Claim.run and outcome.next_stage is None
    assert job.state == JobState.succeeded, job.error
    assert job.progress == 100.0 and job.stage_progress == {"traits": 100.0} and job.stage_seconds["traits"] > 0
    with session_factory(runner.engine)() as session:
        artifacts = {a.name: a for a in session.scalars(select(Artifact).where(Artifact.job_id == job_id))}
        height = session.scalar(select(Observation.value).where(Observation.trait == "plant_height"))
    assert {"traits.json", "plant.ply", "plant.png"} <= set(artifacts)
    for artifact in artifacts.values():
        assert runner.storage.path(artifact.path).stat().st_size == artifact.size
    assert height == pytest.approx(twin.truth["plant_height"], rel=0.03)
    assert not list((runner.storage.root / f"projects/{job.project_id}/jobs/{job_id}").glob(".traits.partial-*"))

    # A duplicate message for the finished job does nothing; a rerun replaces, never duplicates.
    assert runner.run(job_id, "traits").claim is jobs.Claim.finished
    before = sorted(_observations(settings, job_id))
    with transaction(runner.sessions) as session:
        job = session.get(Job, job_id)
        job.state, job.stage_progress, job.progress = JobState.queued, {}, 0.0
    assert runner.run(job_id, "traits").claim is jobs.Claim.run
    assert sorted(_observations(settings, job_id)) == before


def test_a_fruit_job_measures_its_two_captures_and_stores_the_fruit_traits(tmp_path):
    from phenomvs.synth.fruit import make_fruit_twin

    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    fruit = make_fruit_twin(seed=3)
    job_id = cloud_job(settings, [fruit.captures["A"].cloud, fruit.captures["B"].cloud], stages=("fruit",),
                        kind=CaptureKind.fruit)
    Runner(settings, worker="test").run(job_id, "fruit")
    job = _job(settings, job_id)
    assert job.state == JobState.succeeded, job.error
    with session_factory(make_engine(settings.database_url))() as session:
        values = dict(session.execute(select(Observation.trait, Observation.value)).all())
        names = set(session.scalars(select(Artifact.name).where(Artifact.job_id == job_id)))
    assert {"fruit.json", "fruit.ply"} <= names
    assert values["transverse_diameter"] == pytest.approx(fruit.truth["transverse_diameter"], rel=0.02)
    assert values["fruit_volume"] == pytest.approx(fruit.truth["fruit_volume"], rel=0.05)


def test_a_running_stage_stops_when_its_job_is_canceled_and_stores_nothing(tmp_path):
    import threading

    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    job_id = cloud_job(settings, make_twin(stage=6, seed=3, n_points=300_000).cloud)
    runner = Runner(settings, worker="test")
    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(run=runner.run(job_id, "traits")))
    thread.start()
    _wait(settings, job_id, lambda j: j.state == JobState.running, 60, "the stage to start")
    with transaction(runner.sessions) as session:
        session.get(Job, job_id).cancel_requested = True
    thread.join(timeout=120)
    assert not thread.is_alive()
    job = _job(settings, job_id)
    assert outcome["run"].claim is jobs.Claim.canceled and job.state == JobState.canceled
    assert job.finished_at is not None and job.stage_progress.get("traits", 0) < 100
    assert _observations(settings, job_id) == []
    workdir = runner.storage.root / f"projects/{job.project_id}/jobs/{job_id}"
    assert not (workdir / "traits").exists() and not list(workdir.glob(".traits.partial-*"))


def test_a_bad_cloud_fails_the_job_with_an_actionable_error(tmp_path):
    import numpy as np

    from phenomvs.cloud.pointcloud import PointCloud

    settings = _settings(tmp_path, f"sqlite:///{tmp_path / 'db.sqlite'}")
    _schema(settings.database_url)
    far_apart = PointCloud(np.random.default_rng(0).uniform(0, 500, (2000, 3)))  # hundreds of metres: not a plant
    job_id = cloud_job(settings, far_apart)
    Runner(settings, worker="test").run(job_id, "traits")
    job = _job(settings, job_id)
    assert job.state == JobState.failed
    assert job.error["code"] == "bad_input" and job.error["stage"] == "traits" and job.error["hint"]
    assert job.error["message"]


# ------------------------------------------------------------------ real workers


def _postgres_database() -> str:
    import psycopg

    name = database_name("phenomvs_worker")
    try:
        with psycopg.connect("host=127.0.0.1 port=5432 user=root dbname=postgres", autocommit=True,
                             connect_timeout=3) as connection:
            connection.execute(f'CREATE DATABASE "{name}"')
    except psycopg.OperationalError as exc:
        _missing(f"PostgreSQL on 127.0.0.1:5432 is not reachable ({exc})")
    return name


def _drop_database(name: str) -> None:
    import psycopg

    with psycopg.connect("host=127.0.0.1 port=5432 user=root dbname=postgres", autocommit=True) as connection:
        connection.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _missing(reason: str):
    if os.environ.get("PHENOMVS_REQUIRE_SERVICES") == "1":
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture
def postgres_redis(tmp_path):
    import redis

    try:
        client = redis.Redis.from_url(REDIS, socket_connect_timeout=2)
        client.flushdb()
    except redis.exceptions.ConnectionError as exc:
        _missing(f"Redis on 127.0.0.1:6379 is not reachable ({exc})")
    name = _postgres_database()
    settings = _settings(tmp_path, f"{POSTGRES}/{name}", REDIS)
    _schema(settings.database_url)
    yield settings
    make_engine(settings.database_url).dispose()
    _drop_database(name)
    client.flushdb()


def _start_worker(settings: ServiceSettings, log: Path) -> subprocess.Popen:
    from phenomvs.cli.serve import worker_command

    environment = {**os.environ, "DATABASE_URL": settings.database_url, "BROKER_URL": settings.broker_url,
                   "STORAGE_DIR": str(settings.storage_dir), "PHENOMVS_STATE_DIR": str(settings.state_dir),
                   "PHENOMVS_STALE_AFTER_S": "6", "PHENOMVS_SWEEP_INTERVAL_S": "2"}
    return subprocess.Popen(worker_command("reconstruct,traits"), env=environment, stdout=open(log, "ab"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def _kill(worker: subprocess.Popen, sig=signal.SIGKILL) -> None:
    try:
        os.killpg(worker.pid, sig)
    except ProcessLookupError:
        pass
    worker.wait(timeout=30)


def _wait(settings, job_id, condition, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = _job(settings, job_id)
        if condition(job):
            return job
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}: job is {job.state.value} at {job.progress}%, {job.log[-3:]}")


@pytest.mark.slow
def test_a_worker_killed_mid_stage_leaves_a_job_that_a_new_worker_finishes(postgres_redis, tmp_path):
    from phenomvs.store.queue import enqueue_job

    settings = postgres_redis
    twin = make_twin(stage=5, seed=2, n_points=200_000)
    job_id = cloud_job(settings, twin.cloud)
    log = tmp_path / "worker.log"
    first = _start_worker(settings, log)
    try:
        assert enqueue_job(settings, job_id) == "traits"
        _wait(settings, job_id, lambda j: j.state == JobState.running and j.heartbeat_at is not None, 120,
              "the first worker to start the stage")
        time.sleep(1.5)
    finally:
        _kill(first)
    assert _job(settings, job_id).state == JobState.running  # killed in the middle: nobody recorded an end

    second = _start_worker(settings, log)
    try:
        job = _wait(settings, job_id, lambda j: j.state.finished, 240, "the second worker to finish the job")
    finally:
        _kill(second, signal.SIGTERM)
    assert job.state == JobState.succeeded, (job.error, log.read_text()[-3000:])
    assert job.attempts == 2
    rows = _observations(settings, job_id)
    assert len(rows) == len(set(rows)) > 10  # every (trait, element) once
    with session_factory(make_engine(settings.database_url))() as session:
        assert session.scalar(select(func.count()).select_from(Artifact).where(Artifact.job_id == job_id)) >= 3


@pytest.mark.slow
def test_queued_jobs_run_once_each_and_the_worker_logs_json_lines_with_the_job_id(postgres_redis, tmp_path):
    import json

    from phenomvs.store.queue import enqueue_job

    settings = postgres_redis
    twin = make_twin(stage=2, seed=4, n_points=40_000)
    job_ids = [cloud_job(settings, twin.cloud, options={"traits": {"organs": False}}) for _ in range(2)]
    log = tmp_path / "worker.log"
    worker = _start_worker(settings, log)
    try:
        for job_id in job_ids:
            enqueue_job(settings, job_id)
        for job_id in job_ids:
            job = _wait(settings, job_id, lambda j: j.state.finished, 120, "the job to finish")
            assert job.state == JobState.succeeded, job.error
            assert job.attempts == 1
    finally:
        _kill(worker, signal.SIGTERM)
    lines = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    finished = {line["job_id"] for line in lines if line.get("message") == "stage traits finished"}
    assert finished == set(job_ids)
    assert all({"time", "level", "logger"} <= set(line) for line in lines)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
