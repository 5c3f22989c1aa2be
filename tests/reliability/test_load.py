"""Load: ``phenomvs serve`` (uvicorn, one process, --no-worker so no job eats the 2 cores) on PostgreSQL and a
private Redis, and a SECOND process on loopback (load_client.py, asyncio httpx) with 200 concurrent clients
polling job status and pulling plant time series while 10 photo sets upload. Passes when no request fails;
the latency percentiles are printed (``LOAD {...}``) and written to ``PHENOMVS_LOAD_REPORT`` when set, for
docs/benchmarks.md (targets: status p99 < 20 ms, time series p99 < 100 ms); ``PHENOMVS_LOAD_TRACE`` names a
file for every request's kind, start time and latency, to find when the slow ones happened."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import httpx
import pytest

from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Capture, CaptureSource, Job, Observation, Plant, Project
from reliability.conftest import admin_key
from reliability.services import PrivateRedis, free_port, kill

CLIENTS = int(os.environ.get("PHENOMVS_LOAD_CLIENTS", "200"))
SECONDS = float(os.environ.get("PHENOMVS_LOAD_SECONDS", "20"))
#: Seconds each client waits between its requests: a dashboard that refreshes every second (most refresh every
#: 5-30 s). 0.05 turns the test into a saturation run: the server's throughput, with latency = queueing.
THINK_S = float(os.environ.get("PHENOMVS_LOAD_THINK_S", "1.0"))
#: Each wait is THINK_S times a factor drawn from [1 - JITTER, 1 + JITTER] (load_client.py says why); 0: all equal.
THINK_JITTER = float(os.environ.get("PHENOMVS_LOAD_THINK_JITTER", "0.5"))
#: uvicorn processes of the API, as `phenomvs serve --api-processes` (docker-compose runs 2).
API_PROCESSES = int(os.environ.get("PHENOMVS_LOAD_API_PROCESSES", "2"))
UPLOADS = 10


def _seed(url: str) -> dict:
    """A project of 20 plants, each with 30 days of plant_height; 40 jobs to poll; 10 empty photo captures."""
    engine = make_engine(url)
    start = datetime(2026, 4, 1, 9, tzinfo=timezone.utc)
    with transaction(session_factory(engine)) as session:
        project = Project(name="load")
        session.add(project)
        session.flush()
        plants, jobs, uploads = [], [], []
        for p in range(20):
            plant = Plant(project_id=project.id, code=f"1-{p + 1}", row=1, column=p + 1)
            session.add(plant)
            session.flush()
            plants.append(plant.id)
            for day in range(30):
                capture = Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.cloud,
                                  captured_at=start + timedelta(days=day))
                session.add(capture)
                session.flush()
                session.add(Observation(project_id=project.id, plant_id=plant.id, capture_id=capture.id,
                                        captured_at=capture.captured_at, trait="plant_height", element=0,
                                        value=0.1 + 0.02 * day, unit="m"))
                if day < 2:
                    job = Job(project_id=project.id, capture_id=capture.id, stages=["traits"], options={})
                    session.add(job)
                    session.flush()
                    jobs.append(job.id)
        for i in range(UPLOADS):
            capture = Capture(project_id=project.id, plant_id=plants[i], source=CaptureSource.photos, groups={},
                              captured_at=start + timedelta(days=40, minutes=i))
            session.add(capture)
            session.flush()
            uploads.append(capture.id)
        answer = {"project": project.id, "plants": plants, "jobs": jobs, "captures": uploads}
    engine.dispose()
    return answer


@pytest.mark.slow
def test_200_clients_poll_and_pull_series_while_10_photo_sets_upload_without_errors(pg_url, tmp_path):
    key = admin_key(pg_url)
    spec = {**_seed(pg_url), "clients": CLIENTS, "uploads": UPLOADS, "seconds": SECONDS, "think_s": THINK_S,
            "think_jitter": THINK_JITTER, "photos_per_set": 5,
            "trace": os.environ.get("PHENOMVS_LOAD_TRACE")}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    redis = PrivateRedis(tmp_path / "redis")
    redis.start()
    port = free_port()
    environment = {**os.environ, "DATABASE_URL": pg_url, "BROKER_URL": redis.url,
                   "STORAGE_DIR": str(tmp_path / "storage"), "PHENOMVS_STATE_DIR": str(tmp_path / "state")}
    server = subprocess.Popen([sys.executable, "-m", "phenomvs", "serve", "--port", str(port), "--no-worker",
                               "--api-processes", str(API_PROCESSES)],
                              env=environment, stdout=open(tmp_path / "serve.log", "ab"), stderr=subprocess.STDOUT,
                              start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert server.poll() is None, (tmp_path / "serve.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "phenomvs serve did not become ready"
            time.sleep(0.5)
        client = subprocess.run([sys.executable, str(Path(__file__).with_name("load_client.py")), url, key.secret,
                                 str(tmp_path / "spec.json")], capture_output=True, text=True,
                                timeout=SECONDS + 240)
        assert client.returncode == 0, client.stderr[-2000:]
        result = json.loads(client.stdout.strip().splitlines()[-1])
        result.update(think_s=THINK_S, think_jitter=THINK_JITTER, api_processes=API_PROCESSES)
        print(f"LOAD {json.dumps(result)}")
        with httpx.Client(base_url=url, headers=key.headers, timeout=60) as http:
            groups = [http.get(f"/api/v1/projects/{spec['project']}/captures/{c}").json()["groups"]
                      for c in spec["captures"]]
    finally:
        kill(server, 15)
        redis.stop()
    if target := os.environ.get("PHENOMVS_LOAD_REPORT"):
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(json.dumps(result, indent=2))
    assert result["errors"] == 0, result["first_errors"]
    assert result["upload"]["n"] == UPLOADS and groups == [{"upper": 5}] * UPLOADS
    assert result["status"]["n"] > CLIENTS and result["series"]["n"] > CLIENTS / 2
