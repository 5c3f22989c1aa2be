"""Webhooks against a real HTTP receiver on loopback: signed bodies (HMAC-SHA256), retries with backoff after a
5xx, the delivery log through the API, a receiver that is down ending in ``failed``, and events delivered once."""

from __future__ import annotations

import json
import threading
import time
from datetime import datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from corpus import ply_ascii
from fastapi.testclient import TestClient

from phenomvs.store import jobs
from phenomvs.store.db import transaction
from phenomvs.store.webhooks import verify

API = "/api/v1"
SECRET = "s3cret-for-the-test-receiver"


class Receiver:
    """A local HTTP server that records each POST and answers with the next of ``statuses`` (then 200)."""

    def __init__(self, statuses: list[int]) -> None:
        self.requests: list[dict] = []
        self.statuses = list(statuses)
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - the http.server API
                body = self.rfile.read(int(self.headers["Content-Length"]))
                outer.requests.append({"headers": dict(self.headers), "body": body, "time": time.monotonic()})
                status = outer.statuses.pop(0) if outer.statuses else 200
                self.send_response(status)
                self.send_header("Content-Length", "2")
                self.end_headers()
                self.wfile.write(b"ok")

            def log_message(self, *args):  # quiet
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def events(self) -> list[tuple[str, dict]]:
        return [(r["headers"]["X-PhenoMVS-Event"], json.loads(r["body"])) for r in self.requests]


@pytest.fixture
def receiver():
    server = Receiver([500])  # the first delivery fails once
    yield server
    server.close()


@pytest.fixture
def live(settings):
    from phenomvs_api.app import create_app

    app = create_app(settings)
    app.state.webhook_poll_s, app.state.webhook_backoff_s, app.state.webhook_max_attempts = 0.1, 0.2, 3
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _wait(predicate, timeout: float = 15.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_signed_events_are_delivered_with_retries_and_logged(live, accounts, sessions, receiver):
    admin = accounts.user()
    h = admin.headers
    project = live.post(f"{API}/projects", json={"name": "hooks"}, headers=h).json()["id"]
    plant = live.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
    before = live.post(f"{API}/projects/{project}/captures", headers=h, json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
    made = live.post(f"{API}/projects/{project}/webhooks", headers=h, json={"url": receiver.url, "secret": SECRET})
    assert made.status_code == 201, made.text
    hook = made.json()
    assert hook["secret"] == SECRET and "secret" not in live.get(f"{API}/projects/{project}/webhooks/{hook['id']}",
                                                                  headers=h).json()
    capture = live.post(f"{API}/projects/{project}/captures", headers=h, json={
        "plant_id": plant, "captured_at": "2026-05-02T09:00:00Z", "source": "cloud"}).json()["id"]
    live.post(f"{API}/projects/{project}/captures/{capture}/cloud", headers=h,
              files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0, 0, 1), (1, 0, 0)])))]).raise_for_status()
    job = live.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=h).json()
    stage = job["stages"][-1]["name"]
    with transaction(sessions) as session:  # the worker runs and finishes the job
        assert jobs.claim_stage(session, job["id"], stage, "worker-1") == jobs.Claim.run
    with transaction(sessions) as session:
        jobs.complete_stage(session, session.get(jobs.Job, job["id"]), stage, [], None, 0.5)
    failing = live.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=h).json()
    with transaction(sessions) as session:
        jobs.fail_job(session, failing["id"], "no_plant", "the cloud holds no plant")

    _wait(lambda: {e for e, _ in receiver.events()} >= {"capture.created", "job.succeeded", "job.failed"},
          what="three events")
    time.sleep(0.5)  # a few more dispatcher passes: nothing is delivered twice
    for request in receiver.requests:
        assert verify(SECRET, request["body"], request["headers"]["X-PhenoMVS-Signature"])
        assert not verify("another secret", request["body"], request["headers"]["X-PhenoMVS-Signature"])
    delivered = {}
    for event, body in receiver.events():
        delivered.setdefault(event, []).append(body)
    assert [b["data"]["capture_id"] for b in delivered["capture.created"]] == [capture] * len(
        delivered["capture.created"]), "the capture made before the webhook is not sent"
    assert before not in [b["data"]["capture_id"] for b in delivered["capture.created"]]
    assert delivered["job.succeeded"][-1]["data"]["job_id"] == job["id"]
    assert delivered["job.failed"][-1]["data"]["error"]["code"] == "no_plant"
    # Exactly one request per event, plus the one retried after the 500.
    assert len(receiver.requests) == 4
    assert len({b["id"] for bodies in delivered.values() for b in bodies}) == 3

    log = live.get(f"{API}/projects/{project}/webhooks/{hook['id']}/deliveries", headers=h).json()["items"]
    assert sorted(d["event"] for d in log) == ["capture.created", "job.failed", "job.succeeded"]
    assert all(d["state"] == "delivered" and d["last_status"] == 200 for d in log)
    retried = [d for d in log if d["attempts"] == 2]
    assert len(retried) == 1 and retried[0]["log"][0]["status"] == 500 and retried[0]["log"][1]["status"] == 200
    summary = live.get(f"{API}/projects/{project}/webhooks", headers=h).json()["items"][0]
    assert summary["deliveries"] == {"delivered": 3}


def test_a_receiver_that_is_down_ends_in_failed_after_the_retries(live, accounts):
    h = accounts.user().headers
    project = live.post(f"{API}/projects", json={"name": "down"}, headers=h).json()["id"]
    plant = live.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
    dead = Receiver([])
    url = dead.url
    dead.close()  # nothing listens there any more
    hook = live.post(f"{API}/projects/{project}/webhooks", headers=h,
                     json={"url": url, "events": ["capture.created"]}).json()
    assert len(hook["secret"]) >= 32
    live.post(f"{API}/projects/{project}/captures", headers=h, json={
        "plant_id": plant, "captured_at": "2026-05-02T09:00:00Z", "source": "photos"}).raise_for_status()
    deliveries = f"{API}/projects/{project}/webhooks/{hook['id']}/deliveries"
    failed = _wait(lambda: [d for d in live.get(deliveries, headers=h).json()["items"] if d["state"] == "failed"],
                   what="the delivery to fail")
    assert failed[0]["attempts"] == 3 and "Connect" in failed[0]["last_error"]
    times = [datetime.fromisoformat(entry["time"]) for entry in failed[0]["log"]]
    gaps = [(b - a).total_seconds() for a, b in zip(times, times[1:])]
    assert len(times) == 3 and gaps[0] >= 0.2 and gaps[1] >= 0.4, gaps  # backoff 0.2 s, doubling
    bad = live.post(f"{API}/projects/{project}/webhooks", headers=h, json={"url": "ftp://example.org/x"})
    assert bad.status_code == 422


@pytest.mark.parametrize("address, allow_private, refused", [
    ("127.0.0.1", False, "this machine"), ("::1", False, "this machine"), ("10.1.2.3", False, "private"),
    ("192.168.0.7", False, "private"), ("169.254.169.254", False, "link-local"), ("169.254.169.254", True, "link-local"),
    ("::ffff:127.0.0.1", False, "this machine"), ("0.0.0.0", True, "unicast"), ("224.0.0.1", True, "unicast"),
    ("100.64.0.1", False, "private"), ("127.0.0.1", True, None), ("10.1.2.3", True, None),
    ("93.184.215.14", False, None), ("2606:4700::1111", False, None),
])
def test_webhook_addresses_that_are_not_public_are_refused(address, allow_private, refused):
    from phenomvs.store.webhooks import refused_address

    why = refused_address(address, allow_private)
    assert (why is None) if refused is None else (why is not None and refused in why), why


def test_a_webhook_to_a_private_host_is_refused_when_registered_and_when_delivered(settings, sessions, accounts):
    """Registering: 422 naming the address. Delivering (the host may resolve elsewhere by then): failed at once,
    no retries, nothing sent."""
    import dataclasses

    import httpx

    from phenomvs.store.db import transaction
    from phenomvs.store.models import Project
    from phenomvs.store.webhook_models import Webhook, WebhookDelivery
    from phenomvs.store.webhooks import deliver_due
    from phenomvs_api.app import create_app

    strict = dataclasses.replace(settings, webhook_allow_private=False)
    owner = accounts.user()
    with TestClient(create_app(strict), raise_server_exceptions=False) as client:
        project = client.post(f"{API}/projects", json={"name": "ssrf"}, headers=owner.headers).json()["id"]
        for url in ("http://127.0.0.1:9/x", "http://localhost:8000/hook", "http://169.254.169.254/latest/meta-data",
                    "http://[::1]/x", "http://10.0.0.5/x"):
            answer = client.post(f"{API}/projects/{project}/webhooks", headers=owner.headers, json={"url": url})
            assert answer.status_code == 422, (url, answer.text)
            error = answer.json()["error"]
            assert error["code"] == "webhook_target_refused" and "resolves to" in error["message"], error
        assert client.get(f"{API}/projects/{project}/webhooks", headers=owner.headers).json()["items"] == []

    receiver = Receiver([])
    try:
        with transaction(sessions) as session:
            hook = Webhook(project_id=session.get(Project, project).id, url=receiver.url, secret="s" * 32,
                           events=["capture.created"], active=True)
            session.add(hook)
            session.flush()
            session.add(WebhookDelivery(webhook_id=hook.id, project_id=project, event="capture.created",
                                        event_key="capture.created:1", payload={"capture_id": 1}))
        with httpx.Client() as http:
            assert deliver_due(sessions, http, allow_private=False) == 1
        with sessions() as session:
            delivery = session.query(WebhookDelivery).one()
        assert delivery.state == "failed" and delivery.attempts == 1, delivery.last_error
        assert delivery.last_error.startswith("refused:") and receiver.requests == []
    finally:
        receiver.close()
