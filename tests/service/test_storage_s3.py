"""Storage on an S3-compatible store, against a real S3 server on loopback (moto in server mode, a subprocess):
the storage's own round trip (multipart included), the API storing uploads in the bucket and answering downloads
with a 307 to a presigned URL, a worker whose outputs land in the bucket, and a missing bucket told plainly."""

from __future__ import annotations

import hashlib
import os
import socket
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import boto3
import httpx
import pytest
from corpus import jpeg
from fastapi.testclient import TestClient
from sqlalchemy import select

from conftest import Accounts, cloud_job
from phenomvs.cli.upload import upload_photos
from phenomvs.store import migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Artifact, Job, JobState
from phenomvs.store.runner import Runner
from phenomvs.store.s3 import S3Storage
from phenomvs.store.settings import MiB, ServiceSettings
from phenomvs.store.storage import StorageError, open_storage
from phenomvs.synth import make_twin

API = "/api/v1"
#: Credentials moto accepts (it checks none); set for boto3 in this module only.
AWS_ENV = {"AWS_ACCESS_KEY_ID": "phenomvs-test", "AWS_SECRET_ACCESS_KEY": "phenomvs-test-secret",
           "AWS_DEFAULT_REGION": "us-east-1"}


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def aws_env():
    with pytest.MonkeyPatch.context() as patch:
        for name, value in AWS_ENV.items():
            patch.setenv(name, value)
        for name in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3"):
            patch.delenv(name, raising=False)
        yield


@contextmanager
def _moto_server(log: Path, **env: str):
    """A moto S3 server on a free loopback port, as a subprocess: yields its URL once it answers."""
    port = _free_port()
    with open(log, "wb") as out:
        server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                                  stdout=out, stderr=subprocess.STDOUT, env={**os.environ, **env})
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                httpx.get(url, timeout=1)
                break
            except httpx.TransportError:
                if server.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"moto server did not start: {log.read_text()[-2000:]}")
                time.sleep(0.1)
        yield url
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture(scope="module")
def endpoint(aws_env, tmp_path_factory):
    """The URL of a moto S3 server started for this module (it checks no credentials)."""
    with _moto_server(tmp_path_factory.mktemp("moto") / "server.log") as url:
        yield url


@pytest.fixture
def s3(endpoint):
    return boto3.client("s3", endpoint_url=endpoint)


@pytest.fixture
def bucket(s3) -> str:
    """A fresh, empty bucket for one test."""
    name = f"phenomvs-{uuid.uuid4().hex[:12]}"
    s3.create_bucket(Bucket=name)
    return name


def _objects(s3, bucket: str) -> dict[str, int]:
    """Every object of the bucket: key -> size (bytes)."""
    pages = s3.get_paginator("list_objects_v2").paginate(Bucket=bucket)
    return {item["Key"]: item["Size"] for page in pages for item in page.get("Contents", [])}


def _settings(tmp_path: Path, endpoint: str, bucket: str, **changes) -> ServiceSettings:
    """Settings on S3 ``bucket`` under the prefix ``site-a``, with a fresh SQLite database migrated to head."""
    url = f"sqlite:///{tmp_path / 'phenomvs.db'}"
    migrate.upgrade(url)
    values = dict(state_dir=tmp_path, database_url=url, broker_url=f"sqla+sqlite:///{tmp_path / 'broker.db'}",
                  storage_dir=tmp_path / "storage", max_upload_bytes=4 * MiB, max_image_pixels=2_000_000,
                  max_images=40, storage_url=f"s3://{bucket}/site-a", s3_endpoint_url=endpoint)
    return ServiceSettings(**{**values, **changes})


def _local_files(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) if root.exists() else []


# ------------------------------------------------------------------ the storage itself


def test_round_trip_of_objects_multipart_included(endpoint, bucket, s3, tmp_path):
    store = S3Storage(bucket, "site-a", local_root=tmp_path / "local", endpoint_url=endpoint,
                      multipart_bytes=5 * MiB)  # S3's smallest part: an 11 MiB file goes up in 3 parts
    assert store.problem() is None and store.ok()
    big = tmp_path / "big.bin"
    big.write_bytes(os.urandom(11 * MiB))
    stored = store.put_file("projects/1/captures/2/cloud/big.bin", big)
    assert stored.size == 11 * MiB and stored.sha256 == hashlib.sha256(big.read_bytes()).hexdigest()
    head = s3.head_object(Bucket=bucket, Key="site-a/projects/1/captures/2/cloud/big.bin")
    assert head["ETag"].strip('"').endswith("-3"), head["ETag"]  # a multipart upload
    assert store.exists("projects/1/captures/2/cloud/big.bin") and store.size("projects/1/captures/2/cloud/big.bin") \
        == 11 * MiB
    assert not store.exists("projects/1/nothing") and big.exists()

    streamed = store.put_stream("projects/1/jobs/3/traits/traits.json", iter([b'{"plant', b'_height": 0.4}']))
    assert streamed.size == 21 and store.read_bytes("projects/1/jobs/3/traits/traits.json") == b'{"plant_height": 0.4}'
    with pytest.raises(Exception, match="larger than the limit"):
        store.put_stream("projects/1/too-big.bin", iter([b"x" * 10, b"y" * 10]), max_bytes=15)
    assert not store.exists("projects/1/too-big.bin")

    staged_key, staged = store.staging()  # staging is local, and move_in uploads and removes the source
    assert staged.is_relative_to(tmp_path / "local") and staged_key.startswith("tmp/")
    (staged / "photo.jpg").write_bytes(jpeg())
    moved = store.move_in("projects/1/captures/2/photos/upper/photo.jpg", staged / "photo.jpg")
    assert moved.sha256 == hashlib.sha256(jpeg()).hexdigest() and not (staged / "photo.jpg").exists()
    store.delete_prefix(staged_key)
    assert not staged.exists()

    fetched = store.fetch("projects/1/captures/2/cloud/big.bin", tmp_path / "out" / "big.bin")
    assert fetched.read_bytes() == big.read_bytes()
    assert b"".join(store.open_range("projects/1/captures/2/cloud/big.bin", 7 * MiB, 10)) == \
        big.read_bytes()[7 * MiB:7 * MiB + 10]
    cached = store.local_path("projects/1/captures/2/photos/upper/photo.jpg", tmp_path / "cache")
    assert cached.read_bytes() == jpeg() and cached.is_relative_to(tmp_path / "cache")
    store.put_stream("projects/1/captures/2/photos/upper/photo.jpg", iter([b"replaced"]))
    assert store.local_path("projects/1/captures/2/photos/upper/photo.jpg", tmp_path / "cache").read_bytes() \
        == b"replaced"  # a changed object is downloaded again

    store.delete("projects/1/captures/2/cloud/big.bin")
    assert not store.exists("projects/1/captures/2/cloud/big.bin")
    store.delete_prefix("projects/1")
    assert _objects(s3, bucket) == {}
    for read in (lambda: store.fetch("projects/1/gone.bin", tmp_path / "gone.bin"),
                 lambda: store.read_bytes("projects/1/gone.bin"), lambda: store.size("projects/1/gone.bin"),
                 lambda: store.local_path("projects/1/gone.bin")):
        with pytest.raises(FileNotFoundError):
            read()
    with pytest.raises(StorageError, match="not a local file"):
        store.path("projects/1/captures/2/cloud/big.bin")


def test_the_download_cache_keeps_under_its_cap_least_recently_used_out_first(endpoint, bucket, tmp_path):
    store = S3Storage(bucket, "site-a", local_root=tmp_path / "local", endpoint_url=endpoint,
                      cache_bytes=2500)  # room for two of the three 1 KiB photos
    keys = [f"projects/1/captures/2/photos/upper/{name}.jpg" for name in "abc"]
    for key in keys:
        store.put_stream(key, iter([os.urandom(1024)]))
    cache = tmp_path / "cache"
    a, b = (store.local_path(key, cache) for key in keys[:2])
    hour_ago = time.time() - 3600
    for path in (a, b):
        os.utime(path, (hour_ago, hour_ago))  # both idle for an hour...
    assert store.local_path(keys[1], cache) == b  # ...then b used again (a cache hit, no download)
    c = store.local_path(keys[2], cache)  # the third download takes the folder past its cap: a goes
    assert not a.exists() and not a.with_name(f".{a.name}.etag").exists()
    assert b.read_bytes() == store.read_bytes(keys[1]) and c.read_bytes() == store.read_bytes(keys[2])
    assert store.local_path(keys[0], cache).read_bytes() == store.read_bytes(keys[0])  # fetched again when asked
    assert sum(p.stat().st_size for p in cache.rglob("*.jpg")) == 3072  # b, c, a: all used in the last 10 min


def test_a_workdir_published_on_one_machine_is_materialized_on_another(endpoint, bucket, s3, tmp_path):
    machine_a = S3Storage(bucket, "site-a", local_root=tmp_path / "a", endpoint_url=endpoint)
    machine_b = S3Storage(bucket, "site-a", local_root=tmp_path / "b", endpoint_url=endpoint)
    work_a = machine_a.work_dir("projects/1/jobs/2")
    assert work_a.is_relative_to(tmp_path / "a") and work_a != machine_a.work_dir("projects/1/jobs/2")  # fresh
    stage = work_a / "reconstruct"
    (stage / "sparse").mkdir(parents=True)
    (stage / "cloud.ply").write_bytes(b"ply 1")
    (stage / "sparse" / "cameras.bin").write_bytes(b"cams")
    assert machine_a.publish("projects/1/jobs/2/reconstruct", stage) == 2
    work_b = machine_b.work_dir("projects/1/jobs/2")
    assert machine_b.materialize("projects/1/jobs/2", work_b) == 2
    assert (work_b / "reconstruct/cloud.ply").read_bytes() == b"ply 1"
    assert (work_b / "reconstruct/sparse/cameras.bin").read_bytes() == b"cams"

    # A rerun publishes what it made now: an output the earlier run had and this one lacks is gone.
    (stage / "sparse" / "cameras.bin").unlink()
    (stage / "cloud.ply").write_bytes(b"ply 2")
    machine_a.publish("projects/1/jobs/2/reconstruct", stage)
    assert _objects(s3, bucket) == {"site-a/projects/1/jobs/2/reconstruct/cloud.ply": 5}
    assert list(machine_b.keys_under("projects/1/jobs")) == [("projects/1/jobs/2/reconstruct/cloud.ply", 5)]
    machine_b.release_work(work_b)
    assert not work_b.exists() and machine_b.read_bytes("projects/1/jobs/2/reconstruct/cloud.ply") == b"ply 2"


def test_open_storage_picks_the_store_from_storage_url(endpoint, bucket, tmp_path):
    local = open_storage(ServiceSettings(state_dir=tmp_path, database_url="sqlite://", broker_url="memory://",
                                         storage_dir=tmp_path / "storage"))
    assert not local.is_remote and local.root == (tmp_path / "storage").resolve()
    elsewhere = open_storage(ServiceSettings(state_dir=tmp_path, database_url="sqlite://", broker_url="memory://",
                                             storage_dir=tmp_path / "storage",
                                             storage_url=f"file://{tmp_path / 'elsewhere'}"))
    assert elsewhere.root == (tmp_path / "elsewhere").resolve()
    remote = open_storage(ServiceSettings(state_dir=tmp_path, database_url="sqlite://", broker_url="memory://",
                                          storage_dir=tmp_path / "storage", storage_url=f"s3://{bucket}/a/b/",
                                          s3_endpoint_url=endpoint))
    assert remote.is_remote and (remote.bucket, remote.prefix) == (bucket, "a/b") and remote.ok()
    with pytest.raises(Exception, match="s3://bucket/prefix"):
        open_storage(ServiceSettings(state_dir=tmp_path, database_url="sqlite://", broker_url="memory://",
                                     storage_dir=tmp_path / "storage", storage_url="ftp://somewhere/x"))


def test_a_missing_bucket_is_a_clear_error_and_readyz_says_so(endpoint, tmp_path):
    store = S3Storage("phenomvs-no-such-bucket", local_root=tmp_path / "local", endpoint_url=endpoint)
    source = tmp_path / "a.bin"
    source.write_bytes(b"abc")
    for attempt in (lambda: store.put_file("projects/1/a.bin", source), lambda: store.exists("projects/1/a.bin"),
                    lambda: store.delete_prefix("projects/1")):
        with pytest.raises(StorageError, match="phenomvs-no-such-bucket .*does not exist"):
            attempt()
    assert "does not exist" in store.problem() and not store.ok()
    unreachable = S3Storage("phenomvs-any", local_root=tmp_path / "local", endpoint_url=f"http://127.0.0.1:"
                            f"{_free_port()}")
    assert "does not answer" in unreachable.problem()

    from phenomvs_api.app import create_app

    settings = _settings(tmp_path, endpoint, "phenomvs-no-such-bucket")
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        ready = client.get("/readyz")
    assert ready.status_code == 503, ready.text
    storage_check = ready.json()["checks"]["storage"]
    assert not storage_check["ok"] and "does not exist" in storage_check["detail"]


def test_refused_credentials_are_a_clear_error(aws_env, tmp_path):
    # moto checks credentials once INITIAL_NO_AUTH_ACTION_COUNT requests have gone by: 0 means from the first.
    with _moto_server(tmp_path / "server.log", INITIAL_NO_AUTH_ACTION_COUNT="0") as strict:
        store = S3Storage("phenomvs-any", local_root=tmp_path / "local", endpoint_url=strict)
        source = tmp_path / "a.bin"
        source.write_bytes(b"abc")
        with pytest.raises(StorageError, match="refused the credentials .*AWS_ACCESS_KEY_ID"):
            store.put_file("projects/1/a.bin", source)
        assert "refused the credentials" in store.problem()


# ------------------------------------------------------------------ the API on S3


def test_api_stores_uploads_in_the_bucket_and_redirects_downloads(endpoint, bucket, s3, tmp_path):
    from phenomvs_api.app import create_app

    settings = _settings(tmp_path, endpoint, bucket)
    accounts = Accounts(session_factory(make_engine(settings.database_url)))
    owner = accounts.user()
    with TestClient(create_app(settings), raise_server_exceptions=False, follow_redirects=False) as client:
        client.headers.update(owner.headers)
        assert client.get("/readyz").json()["checks"]["storage"]["ok"]
        project = client.post(f"{API}/projects", json={"name": "s3"}).json()["id"]
        plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}).json()["id"]
        photos = client.post(f"{API}/projects/{project}/captures", json={
            "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
        files = [("files", ("upper/a.jpg", jpeg())), ("files", ("upper/b.jpg", jpeg(color=(1, 2, 3))))]
        response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", files=files)
        assert response.status_code == 201, response.text
        added = {a["name"]: a for a in response.json()["added"]}
        prefix = f"site-a/projects/{project}/captures/{photos}/photos"
        assert _objects(s3, bucket) == {f"{prefix}/upper/a.jpg": len(jpeg()),
                                        f"{prefix}/upper/b.jpg": len(jpeg(color=(1, 2, 3)))}
        assert _local_files(settings.storage_dir) == []  # staging emptied, nothing durable on local disk

        # A download is a 307 to a presigned URL of the object; following it gives the bytes (and ranges).
        redirect = client.get(added["upper/a.jpg"]["url"])
        assert redirect.status_code == 307, redirect.text
        location = redirect.headers["location"]
        assert location.startswith(endpoint) and "X-Amz-Signature=" in location
        assert httpx.get(location).content == jpeg()
        assert httpx.get(location, headers={"Range": "bytes=2-5"}).content == jpeg()[2:6]
        head = client.head(added["upper/a.jpg"]["url"])
        assert head.status_code == 200 and head.headers["content-length"] == str(len(jpeg()))
        assert client.get(added["upper/a.jpg"]["url"], headers={
            "If-None-Match": f'"{added["upper/a.jpg"]["sha256"]}"'}).status_code == 304

        # A chunked upload: parts staged on local disk, assembled, checked, and the photos moved to the bucket.
        folder = tmp_path / "photos" / "lower"
        folder.mkdir(parents=True)
        for index in range(2):
            (folder / f"img_{index}.jpg").write_bytes(jpeg(200 + 8 * index, 150, color=(20 * index, 150, 40)))
        upload_photos(client, project, photos, folder.parent, part_size=1024, parallel=1)
        assert {key.rsplit("/", 2)[-2] for key in _objects(s3, bucket)} == {"upper", "lower"}
        assert len(_objects(s3, bucket)) == 4 and _local_files(settings.storage_dir) == []

        # Deleting the capture deletes its objects.
        assert client.delete(f"{API}/projects/{project}/captures/{photos}").status_code == 204
    assert _objects(s3, bucket) == {}

    streamed = _settings(tmp_path / "proxy", endpoint, bucket, s3_redirect_downloads=False)
    accounts = Accounts(session_factory(make_engine(streamed.database_url)))
    owner = accounts.user()
    with TestClient(create_app(streamed), raise_server_exceptions=False, follow_redirects=False) as client:
        client.headers.update(owner.headers)
        project = client.post(f"{API}/projects", json={"name": "s3-proxy"}).json()["id"]
        plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}).json()["id"]
        photos = client.post(f"{API}/projects/{project}/captures", json={
            "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
        added = client.post(f"{API}/projects/{project}/captures/{photos}/photos",
                            files=[("files", ("a.jpg", jpeg()))]).json()["added"][0]
        whole = client.get(added["url"])
        assert whole.status_code == 200 and whole.content == jpeg()
        part = client.get(added["url"], headers={"Range": "bytes=3-9"})
        assert part.status_code == 206 and part.content == jpeg()[3:10]


# ------------------------------------------------------------------ a worker on S3

FAST_TRAITS = {"traits": {"organs": False}}


def test_a_worker_reads_inputs_from_the_bucket_and_stores_its_outputs_there(endpoint, bucket, s3, tmp_path):
    settings = _settings(tmp_path, endpoint, bucket)
    runner = Runner(settings, worker="test-s3")
    assert runner.storage.is_remote
    job_id = cloud_job(settings, make_twin(stage=3, seed=5, n_points=20_000).cloud, options=FAST_TRAITS,
                       storage=runner.storage)
    assert runner.run(job_id, "traits").claim.value == "run"
    with session_factory(runner.engine)() as session:
        job = session.get(Job, job_id)
        assert job.state == JobState.succeeded, job.error
        artifacts = {a.name: a for a in session.scalars(select(Artifact).where(Artifact.job_id == job_id))}
    assert {"traits.json", "plant.ply"} <= set(artifacts)
    objects = _objects(s3, bucket)
    for artifact in artifacts.values():
        assert artifact.path.startswith(f"projects/{job.project_id}/jobs/{job_id}/traits/")
        assert objects[f"site-a/{artifact.path}"] == artifact.size
        assert hashlib.sha256(runner.storage.read_bytes(artifact.path)).hexdigest() == artifact.sha256
    # The stage is over: its local workdir is gone, the bucket keeps the outputs.
    assert list((settings.storage_dir / "work").iterdir()) == []
    cached = f"projects/{job.project_id}/captures/{job.capture_id}/cloud/cloud_0.ply"
    assert cached in _local_files(settings.state_dir / "cache")  # the input, kept for the next stage or job

    # Another machine (its own disk, the same database and bucket) reruns the stage from the bucket alone.
    other = replace(settings, state_dir=tmp_path / "machine-b", storage_dir=tmp_path / "machine-b" / "storage")
    with transaction(runner.sessions) as session:
        job = session.get(Job, job_id)
        job.state, job.stage_progress, job.progress = JobState.queued, {}, 0.0
    assert Runner(other, worker="test-s3-b").run(job_id, "traits").claim.value == "run"
    with session_factory(runner.engine)() as session:
        assert session.get(Job, job_id).state == JobState.succeeded
        rerun = {a.name: a.path for a in session.scalars(select(Artifact).where(Artifact.job_id == job_id))}
    assert set(rerun) == set(artifacts)
    assert {f"site-a/{path}" for path in rerun.values()} <= set(_objects(s3, bucket))


def test_a_worker_on_a_missing_bucket_fails_the_job_with_a_storage_error(endpoint, bucket, s3, tmp_path):
    settings = _settings(tmp_path, endpoint, bucket)
    job_id = cloud_job(settings, make_twin(stage=3, seed=5, n_points=2_000).cloud, options=FAST_TRAITS)
    s3.delete_object(Bucket=bucket, Key=_objects(s3, bucket).popitem()[0])
    s3.delete_bucket(Bucket=bucket)
    runner = Runner(settings, worker="test-s3")
    runner.run(job_id, "traits")
    with session_factory(runner.engine)() as session:
        job = session.get(Job, job_id)
    assert job.state == JobState.failed and job.error["code"] == "storage", job.error
    assert "does not exist" in job.error["message"] and "STORAGE_URL" in job.error["hint"]
