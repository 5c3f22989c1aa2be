"""Resumable chunked upload of a photo set: parts in any order, an upload interrupted halfway and resumed across an
API restart by the ``phenomvs upload`` client, size and SHA-256 checks, the content checks of the plain upload,
and the sweep of stale uploads."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from datetime import datetime, timedelta, timezone

import httpx
import pytest
from corpus import jpeg, truncated_jpeg
from fastapi.testclient import TestClient
from live_server import serve

from conftest import stored_files
from phenomvs.cli.upload import upload_photos
from phenomvs.store import chunked
from phenomvs.store.db import transaction
from phenomvs.store.models import Artifact
from phenomvs.store.storage import LocalStorage
from phenomvs.store.upload_models import ChunkedUpload, ChunkedUploadPart

API = "/api/v1"
PART = 1024


@pytest.fixture
def capture(client, accounts):
    member = accounts.user()
    h = member.headers
    project = client.post(f"{API}/projects", json={"name": "chunks"}, headers=h).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
    cap = client.post(f"{API}/projects/{project}/captures", headers=h, json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
    return {"project": project, "capture": cap, "headers": h}


def photo_dir(tmp_path):
    folder = tmp_path / "photos"
    for group, n in (("upper", 2), ("lower", 2)):
        (folder / group).mkdir(parents=True)
        for i in range(n):
            (folder / group / f"img_{i}.jpg").write_bytes(jpeg(200 + 8 * i, 150, color=(20 * i, 150, 40)))
    return folder


def test_interrupted_upload_resumes_across_an_api_restart(capture, settings, tmp_path, sessions):
    from phenomvs_api.app import create_app

    folder = photo_dir(tmp_path)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        client.headers.update(capture["headers"])
        first = upload_photos(client, capture["project"], capture["capture"], folder, part_size=PART, parallel=3,
                              stop_after_parts=0)
        total = first.parts_total
        assert total >= 8 and first.parts_sent == 0  # several parts per photo
        half = upload_photos(client, capture["project"], capture["capture"], folder, part_size=PART, parallel=3,
                             stop_after_parts=total // 2)
        assert half.upload_id == first.upload_id and half.parts_sent == total // 2
        status = client.get(f"{API}/projects/{capture['project']}/uploads/{half.upload_id}").json()
        assert status["state"] == "open" and status["missing_parts"] == total - total // 2
    with sessions() as session:  # nothing is in the capture yet
        assert session.query(Artifact).filter_by(capture_id=capture["capture"]).count() == 0

    # The API was stopped; a new one starts on the same database and storage.
    with TestClient(create_app(settings), raise_server_exceptions=False) as restarted:
        restarted.headers.update(capture["headers"])
        resumed = upload_photos(restarted, capture["project"], capture["capture"], folder, part_size=PART,
                                parallel=3)
        assert resumed.upload_id == half.upload_id
        assert resumed.parts_already_there == total // 2 and resumed.parts_sent == total - total // 2
        body = resumed.result
        assert body["state"] == "committed" and len(body["result"]["added"]) == 4
        assert body["result"]["capture"]["groups"] == {"lower": 2, "upper": 2}
        # Every stored photo is byte for byte the local file.
        for added in body["result"]["added"]:
            local = folder / added["name"]
            assert added["sha256"] == hashlib.sha256(local.read_bytes()).hexdigest()
            content = restarted.get(f"{API}/projects/{capture['project']}/artifacts/{added['id']}/content")
            assert content.status_code == 200 and content.content == local.read_bytes()
        # A retried commit answers the first result; the staging parts are gone.
        again = restarted.post(f"{API}/projects/{capture['project']}/uploads/{half.upload_id}/commit")
        assert again.status_code == 200 and again.json()["result"] == body["result"]
        assert not [f for f in stored_files(settings) if f.startswith("tmp/")]
        parts = restarted.put(f"{API}/projects/{capture['project']}/uploads/{half.upload_id}/files/0/parts/1",
                              content=b"x" * PART, headers={"Content-Type": "application/octet-stream"})
        assert parts.status_code == 409


def test_parts_are_checked_against_the_declared_sizes_and_hashes(client, capture):
    h, p = capture["headers"], capture["project"]
    good = jpeg(240, 180)
    body = {"files": [{"name": "upper/a.jpg", "size": len(good), "sha256": hashlib.sha256(good).hexdigest()}],
            "part_size": PART}
    made = client.post(f"{API}/projects/{p}/captures/{capture['capture']}/uploads", json=body, headers=h)
    assert made.status_code == 201, made.text
    upload = made.json()
    parts = upload["files"][0]["parts"]
    assert parts == -(-len(good) // PART)
    url = f"{API}/projects/{p}/uploads/{upload['id']}/files/0/parts"
    octet = {**h, "Content-Type": "application/octet-stream"}
    short = client.put(f"{url}/1", content=good[:PART - 1], headers=octet)
    assert short.status_code == 422 and short.json()["error"]["code"] == "wrong_part_size"
    assert client.put(f"{url}/{parts + 1}", content=b"x", headers=octet).status_code == 404
    early = client.post(f"{API}/projects/{p}/uploads/{upload['id']}/commit", headers=h)
    assert early.status_code == 409 and early.json()["error"]["code"] == "incomplete_upload"
    # Parts in reverse order, the first with one byte flipped (same length): the SHA-256 catches it.
    for n in range(parts, 0, -1):
        data = good[(n - 1) * PART:n * PART]
        if n == 1:
            data = bytes([data[0] ^ 0xFF]) + data[1:]
        assert client.put(f"{url}/{n}", content=data, headers=octet).status_code == 200
    bad = client.post(f"{API}/projects/{p}/uploads/{upload['id']}/commit", headers=h)
    assert bad.status_code == 422 and bad.json()["error"]["code"] == "checksum_mismatch"
    status = client.get(f"{API}/projects/{p}/uploads/{upload['id']}", headers=h).json()
    assert status["state"] == "open" and status["files"][0]["received"] == []  # that file's parts are dropped
    for n in range(1, parts + 1):
        assert client.put(f"{url}/{n}", content=good[(n - 1) * PART:n * PART], headers=octet).status_code == 200
    done = client.post(f"{API}/projects/{p}/uploads/{upload['id']}/commit", headers=h)
    assert done.status_code == 200 and done.json()["state"] == "committed", done.text


@pytest.mark.parametrize("part_size", [PART, 1 << 20], ids=["parts", "one-part"])
def test_commit_runs_the_content_checks_of_the_plain_upload(client, capture, settings, part_size):
    h, p = capture["headers"], capture["project"]
    broken = truncated_jpeg()
    body = {"files": [{"name": "a.jpg", "size": len(broken), "sha256": hashlib.sha256(broken).hexdigest()}],
            "part_size": part_size}
    upload = client.post(f"{API}/projects/{p}/captures/{capture['capture']}/uploads", json=body, headers=h).json()
    for n in range(1, upload["files"][0]["parts"] + 1):
        client.put(f"{API}/projects/{p}/uploads/{upload['id']}/files/0/parts/{n}",
                   content=broken[(n - 1) * part_size:n * part_size],
                   headers={**h, "Content-Type": "application/octet-stream"})
    refused = client.post(f"{API}/projects/{p}/uploads/{upload['id']}/commit", headers=h)
    assert refused.status_code == 422, refused.text
    again = client.post(f"{API}/projects/{p}/uploads/{upload['id']}/commit", headers=h)  # same answer, no 500
    assert again.status_code == 422 and again.json()["error"]["code"] == refused.json()["error"]["code"]
    assert not [f for f in stored_files(settings) if f.startswith("projects/")]  # nothing half-stored
    too_big = client.post(f"{API}/projects/{p}/captures/{capture['capture']}/uploads", headers=h, json={
        "files": [{"name": "b.jpg", "size": settings.max_upload_bytes + 1, "sha256": "0" * 64}]})
    assert too_big.status_code == 413


def test_stale_uploads_are_swept(client, capture, settings, sessions):
    h, p = capture["headers"], capture["project"]
    data = jpeg()
    body = {"files": [{"name": "a.jpg", "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}],
            "part_size": PART}
    upload = client.post(f"{API}/projects/{p}/captures/{capture['capture']}/uploads", json=body, headers=h).json()
    client.put(f"{API}/projects/{p}/uploads/{upload['id']}/files/0/parts/1", content=data[:PART],
               headers={**h, "Content-Type": "application/octet-stream"})
    assert [f for f in stored_files(settings) if f.startswith("tmp/chunked/")]
    storage = LocalStorage(settings.storage_dir)
    with transaction(sessions) as session:  # fresh: kept
        assert chunked.sweep_stale(session, storage, 3600) == []
    later = datetime.now(timezone.utc) + timedelta(hours=2)
    with transaction(sessions) as session:
        assert chunked.sweep_stale(session, storage, 3600, now=later) == [upload["id"]]
    with sessions() as session:
        assert session.get(ChunkedUpload, upload["id"]) is None
        assert session.query(ChunkedUploadPart).count() == 0
    assert not [f for f in stored_files(settings) if f.startswith("tmp/chunked/")]
    assert client.get(f"{API}/projects/{p}/uploads/{upload['id']}", headers=h).status_code == 404


class DroppingTransport(httpx.BaseTransport):
    """Every third part upload fails: alternately before it reaches the server, and after (the answer is lost)."""

    def __init__(self, inner: httpx.BaseTransport) -> None:
        self.inner, self.puts = inner, 0

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if request.method != "PUT":
            return self.inner.handle_request(request)
        self.puts += 1
        if self.puts % 6 == 3:
            raise httpx.ConnectError("connection refused", request=request)
        response = self.inner.handle_request(request)
        if self.puts % 6 == 0:
            response.read()
            raise httpx.ReadError("connection reset by peer", request=request)
        return response


def test_the_client_retries_dropped_connections(client, capture, tmp_path):
    folder = photo_dir(tmp_path)
    flaky = httpx.Client(transport=DroppingTransport(client._transport), base_url=client.base_url,
                         headers=capture["headers"])
    stats = upload_photos(flaky, capture["project"], capture["capture"], folder, part_size=PART, parallel=1,
                          backoff_s=0.01)
    assert stats.retries >= 2 and stats.parts_sent == stats.parts_total
    assert stats.result["state"] == "committed" and len(stats.result["result"]["added"]) == 4


def test_the_phenomvs_upload_command_over_real_http(capture, settings, tmp_path, capsys):
    from phenomvs.cli import main
    from phenomvs_api.app import create_app

    folder = photo_dir(tmp_path)
    key = capture["headers"]["Authorization"].split(" ", 1)[1]
    with serve(create_app(settings)) as url:
        code = main(["upload", str(folder), "--api", url, "--key", key, "--project", str(capture["project"]),
                     "--capture", str(capture["capture"]), "--part-size", "1", "--parallel", "2"])
        assert code == 0
        assert "4 photos" in capsys.readouterr().out
        listed = httpx.get(f"{url}{API}/projects/{capture['project']}/captures/{capture['capture']}/artifacts",
                           headers=capture["headers"]).json()["items"]
        assert sorted(a["name"] for a in listed) == ["lower/img_0.jpg", "lower/img_1.jpg", "upper/img_0.jpg",
                                                     "upper/img_1.jpg"]


def test_the_api_sweeps_stale_uploads_by_itself(capture, settings, sessions, monkeypatch):
    from phenomvs_api.app import create_app

    data = jpeg()
    settings = dataclasses.replace(settings, upload_stale_s=0)  # every idle upload is stale at once
    app = create_app(settings)
    app.state.upload_sweep_s = 3600  # the sweep runs at start-up, then hourly
    with TestClient(app, raise_server_exceptions=False) as client:
        client.headers.update(capture["headers"])
        upload = client.post(f"{API}/projects/{capture['project']}/captures/{capture['capture']}/uploads", json={
            "files": [{"name": "a.jpg", "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}]}).json()
    with TestClient(create_app(settings), raise_server_exceptions=False):  # the next start sweeps it
        deadline = time.monotonic() + 10
        while True:
            with sessions() as session:
                if session.get(ChunkedUpload, upload["id"]) is None:
                    break
            assert time.monotonic() < deadline, "the stale upload was not swept"
            time.sleep(0.05)
    assert not [f for f in stored_files(settings) if f.startswith("tmp/chunked/")]
