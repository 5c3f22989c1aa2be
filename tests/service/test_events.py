"""Live progress over real HTTP: the API under uvicorn on a loopback port, server-sent events read with httpx while
the job moves through the same database functions the worker calls."""

from __future__ import annotations

import json
import threading
import time

import httpx
import pytest
from corpus import ply_ascii
from live_server import serve

from phenomvs.store import jobs
from phenomvs.store.db import transaction
from phenomvs.store.models import Job

API = "/api/v1"


@pytest.fixture
def server(settings):
    """The app under uvicorn in a thread: its base URL."""
    from phenomvs_api.app import create_app

    app = create_app(settings)
    app.state.event_poll_s = 0.05
    with serve(app) as url:
        yield url


class Listener:
    """Reads an event stream in a thread; ``events`` is the list of (event, data) received so far."""

    def __init__(self, url: str, headers: dict) -> None:
        self.events: list[tuple[str, dict]] = []
        self.closed = threading.Event()
        self.opened = threading.Event()
        self.content_type = ""
        self.thread = threading.Thread(target=self._read, args=(url, headers), daemon=True)
        self.thread.start()
        assert self.opened.wait(10), "the stream did not open"

    def _read(self, url: str, headers: dict) -> None:
        try:
            with httpx.Client(timeout=httpx.Timeout(30, read=30)) as http, \
                    http.stream("GET", url, headers=headers) as r:
                self.content_type = r.headers.get("content-type", "")
                self.opened.set()
                name = None
                for line in r.iter_lines():
                    if line.startswith("event: "):
                        name = line[7:]
                    elif line.startswith("data: ") and name:
                        self.events.append((name, json.loads(line[6:])))
                        name = None
            self.closed.set()
        except httpx.RemoteProtocolError:  # the server stopped at the end of the test, cutting the stream
            pass

    def wait_for(self, name: str, job_id: int, timeout: float = 10) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for event, data in self.events:
                if event == name and data["job_id"] == job_id:
                    return data
            time.sleep(0.02)
        raise AssertionError(f"no {name} for job {job_id}; got {[(e, d['job_id']) for e, d in self.events]}")


def _cloud_job(http: httpx.Client, project: int, plant: int) -> int:
    capture = http.post(f"{API}/projects/{project}/captures", json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
    http.post(f"{API}/projects/{project}/captures/{capture}/cloud",
              files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0, 0, 1), (1, 0, 0)])))]).raise_for_status()
    job = http.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture})
    assert job.status_code == 202, job.text
    return job.json()["id"]


def test_job_and_project_streams_follow_a_job(server, accounts, sessions):
    member = accounts.user()
    with httpx.Client(base_url=server, headers=member.headers, timeout=30) as http:
        project = http.post(f"{API}/projects", json={"name": "live"}).json()["id"]
        plant = http.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}).json()["id"]
        viewer = accounts.user(project_id=project, role="viewer")
        stream = Listener(f"{server}{API}/projects/{project}/events?timeout=30", viewer.headers)
        assert stream.content_type.startswith("text/event-stream")

        first = _cloud_job(http, project, plant)
        created = stream.wait_for("job.created", first)
        assert created["state"] == "queued" and created["project_id"] == project
        own = Listener(f"{server}{API}/projects/{project}/jobs/{first}/events", viewer.headers)
        assert own.wait_for("job.state", first)["state"] == "queued"

        stage = (http.get(f"{API}/projects/{project}/jobs/{first}").json()["stages"][-1])["name"]
        with transaction(sessions) as session:  # a worker takes the stage ...
            assert jobs.claim_stage(session, first, stage, "worker-1") == jobs.Claim.run
        assert stream.wait_for("stage.started", first)["stage"] == stage
        with transaction(sessions) as session:  # ... reports half of it ...
            jobs.beat(session, first, "worker-1", stage, 0.5)
        moved = own.wait_for("job.progress", first)
        assert moved["stage_progress"][stage] == 50.0 and moved["progress"] > 0
        stream.wait_for("job.progress", first)  # polls coalesce changes: let both streams see this one
        with transaction(sessions) as session:  # ... and finishes it
            jobs.complete_stage(session, session.get(Job, first), stage, [], None, 1.0)
        assert own.wait_for("job.succeeded", first)["progress"] == 100.0
        assert own.closed.wait(5), "a job stream ends with its job"
        stream.wait_for("job.succeeded", first)

        second = _cloud_job(http, project, plant)
        stream.wait_for("job.created", second)
        with transaction(sessions) as session:
            jobs.fail_job(session, second, "bad_cloud", "the cloud holds no plant", "upload the plant's cloud")
        failed = stream.wait_for("job.failed", second)
        assert failed["error"]["code"] == "bad_cloud" and failed["state"] == "failed"
        names = [name for name, data in stream.events if data["job_id"] == first]
        assert names == ["job.created", "stage.started", "job.progress", "job.succeeded"], [
            (n, d["state"], d["stage"], d["progress"]) for n, d in stream.events]

        # Scoped like every route: another project's member gets 404, no key 401.
        outsider = accounts.user()
        assert httpx.get(f"{server}{API}/projects/{project}/events", headers=outsider.headers).status_code == 404
        assert httpx.get(f"{server}{API}/projects/{project}/jobs/{first}/events").status_code == 401
