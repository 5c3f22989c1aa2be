"""Faults, each with a pass condition, on real parts (Celery workers, Redis, PostgreSQL, a file system that
fills up). Every trial prints one ``FAULT`` line with its counts (trials, jobs, lost, duplicated) for
docs/reliability.md.

* Redis (a PRIVATE one, no persistence) killed and restarted while jobs are queued and running: no job lost
  (the orphan sweep sends again what the broker forgot), none duplicated.
* PostgreSQL (a PRIVATE cluster) stopped: the API answers 503 with Retry-After, /healthz still 200; started
  again: the same API process serves again by itself.
* The disk full in the middle of an upload (a real tmpfs of 1 MiB under the storage root): 507 with a clear
  message, nothing half-stored, and the next upload that fits works.
* A worker killed with SIGKILL in the middle of each stage that exists: a new worker finishes the job,
  attempts = 2, every observation once.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import func, select

from phenomvs.cloud.io import write_cloud
from phenomvs.store import migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Artifact, Capture, CaptureSource, Job, JobState, Observation, Plant, Project
from phenomvs.store.settings import ServiceSettings
from phenomvs.store.storage import LocalStorage
from reliability.conftest import admin_key, row_counts, small_settings, stored_files
from reliability.services import PrivatePostgres, PrivateRedis, Tmpfs, kill, start_worker

API = "/api/v1"
FAST_TRAITS = {"traits": {"organs": False}}


def report(name: str, **counts) -> None:
    """One line per trial, for docs/reliability.md (run with -s to see it; also appended to the JSON file
    named by PHENOMVS_RELIABILITY_REPORT)."""
    line = {"fault": name, **counts}
    print(f"FAULT {json.dumps(line)}")
    if target := os.environ.get("PHENOMVS_RELIABILITY_REPORT"):
        with open(target, "a") as handle:
            handle.write(json.dumps(line) + "\n")


def _worker_env(settings: ServiceSettings) -> dict[str, str]:
    return {"DATABASE_URL": settings.database_url, "BROKER_URL": settings.broker_url,
            "STORAGE_DIR": str(settings.storage_dir), "PHENOMVS_STATE_DIR": str(settings.state_dir),
            "PHENOMVS_STALE_AFTER_S": "6", "PHENOMVS_SWEEP_INTERVAL_S": "2", "PHENOMVS_QUEUED_GRACE_S": "4"}


def _project_and_plant(session) -> tuple[Project, Plant]:
    project = Project(name=f"faults-{uuid.uuid4().hex[:6]}")
    session.add(project)
    session.flush()
    plant = Plant(project_id=project.id, code="1-1", row=1, column=1)
    session.add(plant)
    session.flush()
    return project, plant


def _cloud_job(settings: ServiceSettings, cloud, options=None) -> int:
    """A project, plant, capture with an uploaded cloud and a queued traits job on it (rows as the API makes)."""
    storage = LocalStorage(settings.storage_dir)
    sessions = session_factory(make_engine(settings.database_url))
    with transaction(sessions) as session:
        project, plant = _project_and_plant(session)
        capture = Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.cloud,
                          captured_at=datetime(2026, 5, 1, 9, tzinfo=timezone.utc))
        session.add(capture)
        session.flush()
        key = f"projects/{project.id}/captures/{capture.id}/cloud/plant.ply"
        stored = storage.put_file(key, write_cloud(settings.state_dir / f"upload-{uuid.uuid4().hex}.ply", cloud))
        session.add(Artifact(project_id=project.id, capture_id=capture.id, kind="cloud", name="plant.ply", path=key,
                             media_type="application/ply", size=stored.size, sha256=stored.sha256))
        job = Job(project_id=project.id, capture_id=capture.id, stages=["traits"], options=options or FAST_TRAITS)
        session.add(job)
        session.flush()
        return job.id


def _photo_job(settings: ServiceSettings, capture_dir: Path, options: dict) -> int:
    """A photo capture with the rendered photos of ``capture_dir`` uploaded, and a queued reconstruct + traits job."""
    storage = LocalStorage(settings.storage_dir)
    sessions = session_factory(make_engine(settings.database_url))
    with transaction(sessions) as session:
        project, plant = _project_and_plant(session)
        images = sorted((capture_dir / "images").rglob("*.jpg"))
        groups: dict[str, int] = {}
        for path in images:
            groups[path.parent.name] = groups.get(path.parent.name, 0) + 1
        capture = Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.photos, groups=groups,
                          captured_at=datetime(2026, 5, 1, 9, tzinfo=timezone.utc))
        session.add(capture)
        session.flush()
        for path in images:
            name = f"{path.parent.name}/{path.name}"
            key = f"projects/{project.id}/captures/{capture.id}/photos/{name}"
            stored = storage.put_file(key, path)
            session.add(Artifact(project_id=project.id, capture_id=capture.id, kind="photo", name=name, path=key,
                                 media_type="image/jpeg", size=stored.size, sha256=stored.sha256))
        job = Job(project_id=project.id, capture_id=capture.id, stages=["reconstruct", "traits"], options=options)
        session.add(job)
        session.flush()
        return job.id


def _jobs(settings: ServiceSettings, ids: list[int]) -> list[Job]:
    engine = make_engine(settings.database_url)
    try:
        with session_factory(engine)() as session:
            return [session.get(Job, i) for i in ids]
    finally:
        engine.dispose()


def _duplicated(settings: ServiceSettings, ids: list[int]) -> int:
    """Observation rows beyond the first of each (capture, trait, element) of these jobs' captures."""
    engine = make_engine(settings.database_url)
    try:
        with session_factory(engine)() as session:
            captures = [session.get(Job, i).capture_id for i in ids]
            rows = session.execute(select(Observation.capture_id, Observation.trait, Observation.element)
                                   .where(Observation.capture_id.in_(captures))).all()
            return len(rows) - len(set(rows))
    finally:
        engine.dispose()


def _observations(settings: ServiceSettings, job_id: int) -> int:
    engine = make_engine(settings.database_url)
    try:
        with session_factory(engine)() as session:
            capture = session.get(Job, job_id).capture_id
            return session.scalar(select(func.count()).select_from(Observation).where(Observation.capture_id == capture))
    finally:
        engine.dispose()


def _wait_jobs(settings, ids, condition, timeout, what) -> list[Job]:
    deadline = time.monotonic() + timeout
    while True:
        found = _jobs(settings, ids)
        if all(condition(j) for j in found):
            return found
        if time.monotonic() > deadline:
            states = [(j.id, j.state.value, j.progress, j.attempts) for j in found]
            raise AssertionError(f"timed out waiting for {what}: {states}")
        time.sleep(0.3)


@pytest.fixture(scope="module")
def small_twin_cloud():
    from phenomvs.synth import make_twin

    return make_twin(stage=2, seed=4, n_points=30_000).cloud


# ----------------------------------------------------------------- Redis


@pytest.mark.slow
def test_redis_killed_and_restarted_while_jobs_are_queued_and_running_loses_no_job(pg_url, tmp_path,
                                                                                  small_twin_cloud):
    from phenomvs.store.queue import enqueue_job

    redis = PrivateRedis(tmp_path / "redis")
    redis.start()
    settings = small_settings(tmp_path, pg_url, redis.url)
    ids = [_cloud_job(settings, small_twin_cloud) for _ in range(4)]
    worker = start_worker(_worker_env(settings), tmp_path / "worker.log")
    try:
        for job_id in ids:
            assert enqueue_job(settings, job_id) == "traits"
        _wait_jobs(settings, ids[:1], lambda j: j.state != JobState.queued, 120, "the first job to start")
        before = [j.state for j in _jobs(settings, ids)]
        assert JobState.queued in before, "no job was still queued when Redis went down: the trial proves nothing"
        redis.stop()
        time.sleep(3)
        redis.start()  # empty: every queued message is gone
        done = _wait_jobs(settings, ids, lambda j: j.state.finished, 240, "every job to finish after the restart")
    finally:
        kill(worker)
        redis.stop()
    lost = sum(j.state != JobState.succeeded for j in done)
    duplicated = _duplicated(settings, ids)
    report("redis killed and restarted", trials=1, jobs=len(ids), queued_at_kill=before.count(JobState.queued),
           running_at_kill=before.count(JobState.running), lost=lost, duplicated=duplicated,
           attempts=[j.attempts for j in done])
    assert lost == 0, [(j.id, j.state.value, j.error) for j in done]
    assert duplicated == 0
    assert all(_observations(settings, i) > 5 for i in ids)


# ----------------------------------------------------------------- PostgreSQL


@pytest.mark.slow
def test_postgres_restarted_api_answers_503_then_recovers_by_itself(tmp_path):
    postgres = PrivatePostgres()
    postgres.start()
    try:
        migrate.upgrade(postgres.url)
        key = admin_key(postgres.url)
        from phenomvs_api.app import create_app

        app = create_app(small_settings(tmp_path / "state", postgres.url))
        with TestClient(app, raise_server_exceptions=False) as client:
            project = client.post(f"{API}/projects", json={"name": "before"}, headers=key.headers).json()["id"]
            plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=key.headers).json()
            # the plant series takes the fast reads' own connections (phenomvs.store.fastread), not the ORM's
            series = f"{API}/projects/{project}/plants/{plant['id']}/series"
            assert client.get(series, headers=key.headers).status_code == 200
            postgres.stop("immediate")  # as a crash
            down = [client.get(f"{API}/projects", headers=key.headers),
                    client.post(f"{API}/projects", json={"name": "while down"}, headers=key.headers),
                    client.get(series, headers=key.headers)]
            ready = client.get("/readyz")
            alive = client.get("/healthz")
            postgres.start()
            started = time.monotonic()
            while True:
                answer = client.get(f"{API}/projects", headers=key.headers)
                if answer.status_code == 200 or time.monotonic() - started > 30:
                    break
                time.sleep(0.2)
            recovered_s = time.monotonic() - started
            created = client.post(f"{API}/projects", json={"name": "after"}, headers=key.headers)
            ready_after = client.get("/readyz")
            series_after = client.get(series, headers=key.headers)  # its pooled connections died with the server
    finally:
        postgres.remove()
    report("postgres restarted", trials=1, statuses_while_down=[r.status_code for r in down],
           ready_while_down=ready.status_code, recovered_after_s=round(recovered_s, 2))
    for response in down:
        assert response.status_code == 503, response.text
        assert response.json()["error"]["code"] == "unavailable" and response.headers["retry-after"]
        assert "database" in response.json()["error"]["message"]
    assert ready.status_code == 503 and ready.json()["checks"]["database"]["ok"] is False
    assert alive.status_code == 200
    assert answer.status_code == 200, answer.text
    assert [p["name"] for p in answer.json()["items"]] == ["before"]  # the write while down did not happen
    assert created.status_code == 201 and ready_after.status_code == 200
    assert series_after.status_code == 200 and series_after.json() == {"project_id": project, "series": []}


# ----------------------------------------------------------------- disk full


def _noise_jpeg(seed: int, side: int = 460) -> bytes:
    import io

    pixels = np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, "JPEG", quality=95)
    return buffer.getvalue()


def test_disk_full_in_the_middle_of_an_upload_is_507_and_stores_nothing(pg_url, tmp_path):
    """The storage root on a 1 MiB tmpfs; seven noise JPEGs of ~0.25 MiB each fill it in the middle of the upload.
    (A tmpfs, not RLIMIT_FSIZE: the limit would also hit the test process and SQLite, and EFBIG is not the
    ENOSPC a full disk gives; a tmpfs is a real file system that really fills.)

    Sent with its Content-Length, the body is refused before it is read (the disk has less room than it
    announces); streamed without one, the disk fills while it arrives. Both are 507 and leave nothing."""
    import httpx

    from phenomvs_api.app import create_app

    settings = small_settings(tmp_path / "state", pg_url)
    disk = Tmpfs(settings.storage_dir, 1024)
    try:
        key = admin_key(pg_url)
        with TestClient(create_app(settings), raise_server_exceptions=False) as client:
            h = key.headers
            project = client.post(f"{API}/projects", json={"name": f"disk-{uuid.uuid4().hex[:6]}"},
                                  headers=h).json()["id"]
            plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
            capture = client.post(f"{API}/projects/{project}/captures", headers=h, json={
                "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
            url = f"{API}/projects/{project}/captures/{capture}/photos"
            photos = [_noise_jpeg(i) for i in range(7)]
            assert sum(map(len, photos)) > 1.5 * (1 << 20) and sum(map(len, photos)) < settings.max_upload_bytes
            files = [("files", (f"upper/{i}.jpg", p)) for i, p in enumerate(photos)]
            rows, stored = row_counts(pg_url), stored_files(settings.storage_dir)
            announced = client.post(url, headers=h, files=files)
            body = httpx.Request("POST", "http://x", files=files)  # the same multipart body, sent in pieces
            raw = body.read()
            streamed = client.post(url, headers={**h, "Content-Type": body.headers["Content-Type"]},
                                   content=(raw[i:i + 65536] for i in range(0, len(raw), 65536)))
            rows_after, files_after = row_counts(pg_url), stored_files(settings.storage_dir)
            fits = client.post(url, headers=h, files=[("files", ("upper/small.jpg", _noise_jpeg(9, 120)))])
    finally:
        disk.unmount()
    report("disk full mid-upload", trials=2, status=[announced.status_code, streamed.status_code],
           rows_left=sum(rows_after.values()) - sum(rows.values()), files_left=len(files_after) - len(stored),
           next_upload=fits.status_code)
    for answer, words in ((announced, "free"), (streamed, "space")):
        assert answer.status_code == 507, answer.text
        error = answer.json()["error"]
        assert error["code"] == "insufficient_storage" and words in error["message"], error
        assert str(settings.storage_dir) not in error["message"]
    assert rows_after == rows and files_after == stored, "a failed upload left something behind"
    assert fits.status_code == 201, fits.text


# ----------------------------------------------------------------- SIGKILL in each stage


def _stage_job(settings: ServiceSettings, stage: str, tmp_path: Path) -> int:
    """A queued job whose first stage is ``stage``, big enough that the stage runs for seconds after its first
    heartbeat: a 150k-point cloud for ``traits``; 16 rendered photos in one ring (480 px) for ``reconstruct``."""
    from phenomvs.synth import make_twin

    if stage == "traits":
        return _cloud_job(settings, make_twin(stage=5, seed=2, n_points=150_000).cloud, options={})
    from phenomvs.synth.photos import CaptureSpec, render_capture

    twin = make_twin(3, 1, n_points=20_000)
    render_capture(twin, tmp_path / "capture", CaptureSpec(n_photos=16, width=480, ring_count=1, marker_size=0.08))
    floor_z = json.loads((tmp_path / "capture" / "cameras.json").read_text())["floor_z"]
    options = {"reconstruct": {"working_size": 480, "dense_size": 480, "marker_size_mm": 80,
                               "marker_height_mm": floor_z * 1000}, "traits": FAST_TRAITS.get("traits", {})}
    return _photo_job(settings, tmp_path / "capture", options)


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["traits", "reconstruct"])
def test_a_worker_killed_in_the_middle_of_a_stage_leaves_a_job_a_new_worker_finishes(pg_url, tmp_path, stage):
    from phenomvs.store.queue import enqueue_job

    redis = PrivateRedis(tmp_path / "redis")
    redis.start()
    settings = small_settings(tmp_path, pg_url, redis.url)
    job_id = _stage_job(settings, stage, tmp_path)
    log = tmp_path / "worker.log"
    first = start_worker(_worker_env(settings), log)
    try:
        assert enqueue_job(settings, job_id) == stage
        _wait_jobs(settings, [job_id], lambda j: j.state == JobState.running and j.heartbeat_at is not None
                   and j.current_stage == stage, 120, "the first worker to start the stage")
        time.sleep(1.0)
    finally:
        kill(first)
    killed_in = _jobs(settings, [job_id])[0]
    second = start_worker(_worker_env(settings), log)
    try:
        (job,) = _wait_jobs(settings, [job_id], lambda j: j.state.finished, 420, "the second worker to finish")
    finally:
        kill(second)
        redis.stop()
    duplicated = _duplicated(settings, [job_id])
    report(f"worker SIGKILL in {stage}", trials=1, jobs=1, lost=int(job.state != JobState.succeeded),
           duplicated=duplicated, attempts=job.attempts, killed_at_progress=killed_in.progress)
    assert killed_in.state == JobState.running and killed_in.current_stage == stage, \
        "the kill did not land in the middle of the stage"
    assert job.state == JobState.succeeded, (job.error, log.read_text()[-2000:])
    # ``attempts`` counts stage runs started: each stage once, and the killed one once more.
    takeovers = [e for e in job.log if e["message"].startswith("taking over")]
    assert job.attempts == len(job.stages) + 1 and len(takeovers) == 1, json.dumps(job.log, indent=0)
    assert duplicated == 0 and _observations(settings, job_id) > 5


def test_private_services_are_not_the_shared_ones(tmp_path):
    """The fault tests never touch the machine's shared Redis on 6379."""
    redis = PrivateRedis(tmp_path / "r")
    assert redis.port != 6379 and "6379" not in redis.url
    assert Path(redis.folder).is_dir()
