"""End to end over real HTTP: ``phenomvs serve`` (uvicorn and a Celery worker, as ``make run`` starts them)
takes a twin plant's cloud, runs its job to ``succeeded`` and serves traits that match the twin's truth.

Run on the embedded defaults (SQLite, kombu's SQLAlchemy broker, local storage) and on Postgres and Redis.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest

from isolation import database_name, redis_url
from phenomvs.cloud.io import read_cloud, write_cloud
from phenomvs.synth import make_twin

pytestmark = pytest.mark.slow

POSTGRES = "host=127.0.0.1 port=5432 user=root dbname=postgres"
REDIS = redis_url("e2e")  # this worker's own Redis database: flushed before and after the module


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _missing(reason: str):
    if os.environ.get("PHENOMVS_REQUIRE_SERVICES") == "1":
        pytest.fail(reason)
    pytest.skip(reason)


# Module-scoped, the service of a backend (and its database) is started once for all the tests on it: the
# cloud test and the photo test share the postgres-redis one (each works in a project of its own), which saves a
# start (migrations, uvicorn, a Celery worker: 5-9 s) and a stop (2-4 s).
@pytest.fixture(scope="module", params=["embedded", "postgres-redis"])
def backend(request):
    """Environment variables of the service for one backend (nothing for the embedded defaults)."""
    if request.param == "embedded":
        yield {}
        return
    import psycopg
    import redis

    name = database_name("phenomvs_e2e")
    try:
        redis.Redis.from_url(REDIS, socket_connect_timeout=2).flushdb()
        with psycopg.connect(POSTGRES, autocommit=True, connect_timeout=3) as connection:
            connection.execute(f'CREATE DATABASE "{name}"')
    except (psycopg.OperationalError, redis.exceptions.ConnectionError) as exc:
        _missing(f"PostgreSQL or Redis on 127.0.0.1 is not reachable ({exc})")
    yield {"DATABASE_URL": f"postgresql+psycopg://root@127.0.0.1:5432/{name}", "BROKER_URL": REDIS}
    with psycopg.connect(POSTGRES, autocommit=True) as connection:
        connection.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    redis.Redis.from_url(REDIS).flushdb()


@pytest.fixture(scope="module")
def service(backend, tmp_path_factory):
    """The running service of a backend: its base URL, the admin key it printed on first start and its log file."""
    folder = tmp_path_factory.mktemp("serve")
    port = _free_port()
    log = open(folder / "serve.log", "w+")
    environment = {**os.environ, **backend, "PHENOMVS_STATE_DIR": str(folder / "state")}
    process = subprocess.Popen([sys.executable, "-m", "phenomvs", "serve", "--port", str(port)], env=environment,
                               stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        key = _wait_ready(process, url, log)
        yield url, key, folder / "serve.log"
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
        log.close()


def _wait_ready(process, url: str, log) -> str:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if process.poll() is not None:
            log.seek(0)
            raise AssertionError(f"phenomvs serve exited with {process.returncode}:\n{log.read()[-3000:]}")
        log.seek(0)
        printed = log.read()
        found = re.search(r"admin API key\s+(\S+)", printed)
        try:
            if found and httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return found.group(1)
        except httpx.TransportError:
            pass
        time.sleep(0.5)
    log.seek(0)
    raise AssertionError(f"the service did not become ready:\n{log.read()[-3000:]}")


def test_a_twin_cloud_goes_from_upload_to_traits_over_http(service, tmp_path):
    url, key, log = service
    api = httpx.Client(base_url=f"{url}/api/v1", headers={"Authorization": f"Bearer {key}"}, timeout=30)
    twin = make_twin(stage=4, seed=11, n_points=120_000)
    cloud = write_cloud(tmp_path / "plant.ply", twin.cloud)

    project = api.post("/projects", json={"name": "season 2026"}).json()["id"]
    plant = api.post(f"/projects/{project}/plants", json={"code": "10-53", "row": 10, "column": 53}).json()["id"]
    capture = api.post(f"/projects/{project}/captures", json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
    with open(cloud, "rb") as handle:
        upload = api.post(f"/projects/{project}/captures/{capture}/cloud",
                          files=[("file", ("plant.ply", handle, "application/octet-stream"))])
    assert upload.status_code == 201, upload.text
    created = api.post(f"/projects/{project}/jobs", json={"capture_id": capture}, headers={"Idempotency-Key": "j1"})
    assert created.status_code == 202, created.text
    job_id = created.json()["id"]
    again = api.post(f"/projects/{project}/jobs", json={"capture_id": capture}, headers={"Idempotency-Key": "j1"})
    assert again.json()["id"] == job_id  # a retried create is not a second job

    percents, deadline = [], time.monotonic() + 300
    while time.monotonic() < deadline:
        job = api.get(f"/projects/{project}/jobs/{job_id}").json()
        percents.append(job["percent"])
        if job["state"] in ("succeeded", "failed", "canceled"):
            break
        time.sleep(0.5)
    assert job["state"] == "succeeded", job
    assert percents == sorted(percents) and percents[-1] == 100

    traits = api.get(f"/projects/{project}/jobs/{job_id}/traits").json()
    truth = twin.truth
    for name in ("plant_height", "plant_width", "plant_depth"):
        assert traits[name] == pytest.approx(truth[name], rel=0.03), name
    assert abs(traits["node_number"] - truth["node_number"]) <= 1

    series = api.get(f"/projects/{project}/plants/{plant}/series", params={"trait": "plant_height"}).json()
    assert series  # the observation is in the plant's time series
    artifacts = api.get(f"/projects/{project}/jobs/{job_id}/artifacts").json()
    items = artifacts["items"] if isinstance(artifacts, dict) else artifacts
    ply = next(a for a in items if a["name"] == "plant.ply")
    part = api.get(f"/projects/{project}/artifacts/{ply['id']}/content", headers={"Range": "bytes=0-9"})
    assert part.status_code == 206 and part.content == b"ply\nformat"

    # The API's and the worker's JSON log lines both carry the job id.
    lines = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    loggers = {line["logger"] for line in lines if line.get("job_id") == job_id}
    assert {"phenomvs.api.access", "phenomvs.worker"} <= loggers


@pytest.mark.parametrize("backend", ["postgres-redis"], indirect=True)
def test_a_twin_photo_capture_goes_from_upload_to_traits_over_http(service, ring_twin, tmp_path):
    """The photo path: 30 rendered photos in two rings, uploaded in one request, reconstructed and measured."""
    url, key, _ = service
    api = httpx.Client(base_url=f"{url}/api/v1", headers={"Authorization": f"Bearer {key}"}, timeout=60)
    twin, rendered = ring_twin
    floor_z = json.loads((rendered / "cameras.json").read_text())["floor_z"]
    images = sorted((rendered / "images").rglob("*.jpg"))

    project = api.post("/projects", json={"name": "photos"}).json()["id"]
    plant = api.post(f"/projects/{project}/plants", json={"code": "1-1"}).json()["id"]
    capture = api.post(f"/projects/{project}/captures", json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
    files = [("files", (f"{path.parent.name}/{path.name}", path.read_bytes(), "image/jpeg")) for path in images]
    upload = api.post(f"/projects/{project}/captures/{capture}/photos", files=files)
    assert upload.status_code == 201, upload.text
    assert len(upload.json()["added"]) == 30
    options = {"reconstruct": {"working_size": 640, "dense_size": 640, "marker_size_mm": 80,
                               "marker_height_mm": floor_z * 1000}}
    created = api.post(f"/projects/{project}/jobs", json={"capture_id": capture, "options": options})
    assert created.status_code == 202, created.text
    job_id = created.json()["id"]
    assert [stage["name"] for stage in created.json()["stages"]] == ["reconstruct", "traits"]

    deadline = time.monotonic() + 900
    while time.monotonic() < deadline:
        job = api.get(f"/projects/{project}/jobs/{job_id}").json()
        if job["state"] in ("succeeded", "failed", "canceled"):
            break
        time.sleep(0.5)  # a status poll is a few ms; a longer wait only adds to the test's time after the job ends
    assert job["state"] == "succeeded", (job["error"], job["log"][-5:])
    traits = api.get(f"/projects/{project}/jobs/{job_id}/traits").json()
    artifacts = {a["name"]: a["id"] for a in api.get(f"/projects/{project}/jobs/{job_id}/artifacts").json()["items"]}
    assert {"cloud.ply", "report.json", "traits.json", "plant.ply"} <= set(artifacts)
    sizes = {name: traits[name] for name in ("plant_height", "plant_width", "plant_depth")}
    if any(sizes[name] != pytest.approx(twin.truth[name], rel=0.05) for name in sizes):
        # Once in a CI run the width came out 0.99 m against 0.60 (the same run alone passed): say where the
        # plant's extremes lie and keep its files, so that such a run tells what was measured.
        pytest.fail(f"{sizes} against {[round(twin.truth[name], 4) for name in sizes]}; "
                    f"{_plant_extent(api, project, artifacts, tmp_path)}")


def _plant_extent(api: httpx.Client, project: int, artifacts: dict[str, int], folder) -> str:
    """Where a measured plant's points lie (the traits stage's plant.ply, kept in ``folder`` with the
    reconstruction's report): its horizontal extent over all points and over the middle 99.8 %."""
    for name in ("plant.ply", "report.json"):
        (folder / name).write_bytes(api.get(f"/projects/{project}/artifacts/{artifacts[name]}/content").content)
    xy = read_cloud(folder / "plant.ply").points[:, :2]
    every, most = np.ptp(xy, axis=0), np.diff(np.percentile(xy, [0.1, 99.9], axis=0), axis=0)[0]
    return (f"plant.ply: {len(xy)} points, x and y spans {every.round(3).tolist()} m, of the middle 99.8 % "
            f"{most.round(3).tolist()} m; files kept in {folder}")
