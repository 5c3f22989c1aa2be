"""Jobs over the API (create, list, cancel, restart, rerun), artifact downloads with Range and ETag, a job's
traits and the trait time series as JSON and CSV. The worker's writes (progress, artifacts, observations)
are made straight in the database and storage here; the real worker is tested in test_worker*.py."""

from __future__ import annotations

import csv
import hashlib
import io
import json
from datetime import datetime, timezone

import pytest
from corpus import jpeg, ply_ascii
from sqlalchemy import select

from phenomvs.store.db import transaction
from phenomvs.store.models import Artifact, Job, JobState, Observation
from phenomvs.store.storage import LocalStorage

API = "/api/v1"


@pytest.fixture
def project(client, accounts):
    """A member's project with a plant, a cloud capture (uploaded) and a photo capture (uploaded)."""
    owner = accounts.user()
    project_id = client.post(f"{API}/projects", json={"name": "jobs"}, headers=owner.headers).json()["id"]
    plant = client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-53"},
                        headers=owner.headers).json()["id"]

    def capture(source: str, when: str = "2026-05-01T09:00:00Z") -> int:
        return client.post(f"{API}/projects/{project_id}/captures", headers=owner.headers,
                           json={"plant_id": plant, "captured_at": when, "source": source}).json()["id"]

    cloud, photos = capture("cloud"), capture("photos")
    assert client.post(f"{API}/projects/{project_id}/captures/{cloud}/cloud", headers=owner.headers,
                       files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0, 0, 1), (1, 0, 0)])))]).status_code == 201
    assert client.post(f"{API}/projects/{project_id}/captures/{photos}/photos", headers=owner.headers,
                       files=[("files", ("upper/a.jpg", jpeg()))]).status_code == 201
    return {"owner": owner, "id": project_id, "plant": plant, "cloud": cloud, "photos": photos, "capture": capture}


def _job(client, project, capture_key="cloud", **spec) -> dict:
    response = client.post(f"{API}/projects/{project['id']}/jobs", headers=project["owner"].headers,
                           json={"capture_id": project[capture_key], **spec})
    assert response.status_code == 202, response.text
    assert response.headers["location"] == f"{API}/projects/{project['id']}/jobs/{response.json()['id']}"
    return response.json()


def _set(sessions, job_id: int, **values) -> None:
    with transaction(sessions) as session:
        job = session.get(Job, job_id)
        for name, value in values.items():
            setattr(job, name, value)


def test_create_job_defaults_queue_position_and_list(client, project):
    first = _job(client, project)
    assert (first["state"], [s["name"] for s in first["stages"]], first["queue"]) == ("queued", ["traits"], "traits")
    assert first["queue_position"] == 0 and first["percent"] == 0 and first["log"][0]["message"] == "job created"
    second = _job(client, project)
    assert second["queue_position"] == 1
    photo_job = _job(client, project, "photos")
    assert [(s["name"], s["queue"]) for s in photo_job["stages"]] == [("reconstruct", "reconstruct"),
                                                                       ("traits", "traits")]
    assert photo_job["queue"] == "reconstruct" and photo_job["queue_position"] == 0
    listed = client.get(f"{API}/projects/{project['id']}/jobs", headers=project["owner"].headers).json()["items"]
    assert [j["id"] for j in listed] == [photo_job["id"], second["id"], first["id"]]  # newest first
    got = client.get(f"{API}/projects/{project['id']}/jobs/{first['id']}", headers=project["owner"].headers).json()
    assert got["state"] == "queued" and got["options"]["traits"]["skeleton_method"] == "levelset"


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)  # validation only: one database is enough
@pytest.mark.parametrize("spec, status, words", [
    ({"stages": ["skeleton"]}, 422, "unknown stage"),
    ({"stages": ["traits", "traits"]}, 422, "twice"),
    ({"stages": ["reconstruct", "traits"]}, 422, "photo capture"),
    ({"options": {"traits": {"skeleton_method": "magic"}}}, 422, "traits.skeleton_method"),
    ({"options": {"nonsense": 1}}, 422, "nonsense"),
    ({"capture_id": 999999}, 404, "capture 999999"),
])
def test_bad_job_specs_are_refused(client, project, sessions, spec, status, words):
    body = {"capture_id": project["cloud"], **spec}
    response = client.post(f"{API}/projects/{project['id']}/jobs", json=body, headers=project["owner"].headers)
    assert response.status_code == status, response.text
    assert words in response.json()["error"]["message"]
    with sessions() as session:
        assert session.scalars(select(Job)).all() == []


def test_a_capture_without_uploads_cannot_run(client, project):
    empty = project["capture"]("cloud")
    response = client.post(f"{API}/projects/{project['id']}/jobs", json={"capture_id": empty},
                           headers=project["owner"].headers)
    assert response.status_code == 409 and "upload" in response.json()["error"]["message"]


def test_cancel_restart_and_rerun(client, project, sessions):
    headers, base = project["owner"].headers, f"{API}/projects/{project['id']}/jobs"
    job = _job(client, project, "photos")
    canceled = client.post(f"{base}/{job['id']}/cancel", headers=headers)
    assert canceled.status_code == 202 and canceled.json()["state"] == "canceled"
    assert canceled.json()["finished_at"] is not None
    assert client.post(f"{base}/{job['id']}/cancel", headers=headers).status_code == 409
    assert client.post(f"{base}/{job['id']}/rerun", json={"from_stage": "traits"}, headers=headers).status_code == 409
    restarted = client.post(f"{base}/{job['id']}/restart", headers=headers).json()
    assert restarted["state"] == "queued" and restarted["finished_at"] is None and not restarted["cancel_requested"]
    assert client.post(f"{base}/{job['id']}/restart", headers=headers).status_code == 409

    # Running: cancel is a request the worker honours.
    _set(sessions, job["id"], state=JobState.running, current_stage="reconstruct",
         stage_progress={"reconstruct": 40.0, "traits": 0.0}, progress=20.0)
    running = client.post(f"{base}/{job['id']}/cancel", headers=headers).json()
    assert running["state"] == "running" and running["cancel_requested"] is True

    # Failed in reconstruct: a rerun from traits cannot reuse an unfinished reconstruction.
    _set(sessions, job["id"], state=JobState.failed, error={"code": "x", "message": "m", "hint": "h"})
    refused = client.post(f"{base}/{job['id']}/rerun", json={"from_stage": "traits"}, headers=headers)
    assert refused.status_code == 409 and "'reconstruct'" in refused.json()["error"]["message"]
    assert client.post(f"{base}/{job['id']}/rerun", json={"from_stage": "dense"}, headers=headers).status_code == 422

    # Succeeded: rerun from traits keeps the reconstruction's progress and clears the rest.
    _set(sessions, job["id"], state=JobState.succeeded, error=None, stage_progress={"reconstruct": 100.0,
                                                                                     "traits": 100.0},
         stage_seconds={"reconstruct": 300.0, "traits": 12.0}, progress=100.0,
         finished_at=datetime.now(timezone.utc))
    rerun = client.post(f"{base}/{job['id']}/rerun", json={"from_stage": "traits"}, headers=headers)
    assert rerun.status_code == 202, rerun.text
    body = rerun.json()
    assert body["state"] == "queued" and body["queue"] == "traits"
    assert 0 < body["percent"] < 100  # the reconstruction's share of the whole, by the stage weights
    assert [(s["name"], s["percent"], s["seconds"]) for s in body["stages"]] == [("reconstruct", 100.0, 300.0),
                                                                                 ("traits", 0.0, None)]
    assert body["log"][-1]["message"] == "rerun from traits"
    queued = client.get(base, params={"state": "queued"}, headers=headers).json()["items"]
    assert [j["id"] for j in queued] == [job["id"]]
    assert client.get(base, params={"state": "bogus"}, headers=headers).status_code == 422


def _job_artifact(sessions, settings, job_id: int, name: str, data: bytes, media_type: str) -> int:
    """What the worker does with a stage output: file first (atomic), then the row."""
    storage = LocalStorage(settings.storage_dir)
    with transaction(sessions) as session:
        job = session.get(Job, job_id)
        key = f"projects/{job.project_id}/jobs/{job.id}/traits/{name}"
        stored = storage.put_stream(key, [data])
        row = Artifact(project_id=job.project_id, capture_id=job.capture_id, job_id=job.id, stage="traits",
                       kind="result", name=name, path=key, media_type=media_type, size=stored.size,
                       sha256=stored.sha256)
        session.add(row)
        session.flush()
        return row.id


def test_artifact_download_with_range_and_etag(client, project, sessions, settings):
    headers = project["owner"].headers
    job = _job(client, project)
    data = bytes(range(256)) * 4  # 1024 bytes
    artifact_id = _job_artifact(sessions, settings, job["id"], "plant.ply", data, "application/ply")
    listed = client.get(f"{API}/projects/{project['id']}/jobs/{job['id']}/artifacts", headers=headers).json()["items"]
    assert [a["name"] for a in listed] == ["plant.ply"]
    url = listed[0]["url"]
    whole = client.get(url, headers=headers)
    assert whole.status_code == 200 and whole.content == data
    etag = whole.headers["etag"]
    assert etag == f'"{hashlib.sha256(data).hexdigest()}"' and whole.headers["accept-ranges"] == "bytes"
    part = client.get(url, headers={**headers, "Range": "bytes=10-19"})
    assert part.status_code == 206 and part.content == data[10:20]
    assert part.headers["content-range"] == "bytes 10-19/1024"
    assert client.get(url, headers={**headers, "Range": "bytes=1000-"}).content == data[1000:]
    assert client.get(url, headers={**headers, "Range": "bytes=-24"}).content == data[-24:]
    assert client.get(url, headers={**headers, "Range": "bytes=1000-5000"}).content == data[1000:]
    unsatisfiable = client.get(url, headers={**headers, "Range": "bytes=2000-"})
    assert unsatisfiable.status_code == 416 and unsatisfiable.headers["content-range"] == "bytes */1024"
    assert unsatisfiable.json()["error"]["code"] == "range_not_satisfiable"
    assert client.get(url, headers={**headers, "Range": "bytes=5-1"}).status_code == 416
    assert client.get(url, headers={**headers, "Range": "pages=1-2"}).status_code == 200  # ignored, per RFC 9110
    assert client.get(url, headers={**headers, "Range": "bytes=0-1,5-6"}).content == data  # multi-range: whole
    assert client.get(url, headers={**headers, "If-None-Match": etag}).status_code == 304
    assert client.get(url, headers={**headers, "Range": "bytes=0-9", "If-Range": '"stale"'}).status_code == 200
    head = client.head(url, headers=headers)
    assert head.status_code == 200 and head.headers["content-length"] == "1024" and head.content == b""
    meta = client.get(f"{API}/projects/{project['id']}/artifacts/{artifact_id}", headers=headers).json()
    assert meta["size"] == 1024 and meta["job_id"] == job["id"]
    every = client.get(f"{API}/projects/{project['id']}/captures/{project['cloud']}/artifacts",
                       params={"jobs": "true"}, headers=headers).json()["items"]
    assert sorted(a["name"] for a in every) == ["p.ply", "plant.ply"]


def test_job_traits_are_the_result_object(client, project, sessions, settings):
    headers = project["owner"].headers
    job = _job(client, project)
    missing = client.get(f"{API}/projects/{project['id']}/jobs/{job['id']}/traits", headers=headers)
    assert missing.status_code == 404 and "queued" in missing.json()["error"]["message"]
    result = {"schema": "phenomvs.traits/1", "units": "SI", "plant_height": 0.4123, "quality": {"points": 3}}
    _job_artifact(sessions, settings, job["id"], "traits.json", json.dumps(result).encode(), "application/json")
    assert client.get(f"{API}/projects/{project['id']}/jobs/{job['id']}/traits", headers=headers).json() == result


def _observations(sessions, project: dict, client) -> dict:
    """Two plants, three dates, two traits (one a list of two internodes)."""
    other_plant = client.post(f"{API}/projects/{project['id']}/plants", json={"code": "10-54"},
                              headers=project["owner"].headers).json()["id"]
    days = ["2026-05-01T09:00:00Z", "2026-05-08T09:00:00Z", "2026-05-15T09:00:00Z"]
    truth = {}
    with transaction(sessions) as session:
        for p, plant in enumerate((project["plant"], other_plant)):
            for d, day in enumerate(days):
                capture = project["capture"]("cloud", day) if p == 0 else None
                capture = capture or client.post(f"{API}/projects/{project['id']}/captures",
                                                 headers=project["owner"].headers,
                                                 json={"plant_id": plant, "captured_at": day,
                                                       "source": "cloud"}).json()["id"]
                when = datetime.fromisoformat(day.replace("Z", "+00:00"))
                height = 0.1 + 0.05 * d + 0.01 * p
                truth[(plant, "plant_height", 0, d)] = height
                session.add(Observation(project_id=project["id"], plant_id=plant, capture_id=capture, job_id=None,
                                        captured_at=when, trait="plant_height", element=0, value=height, unit="m"))
                for element in (0, 1):
                    session.add(Observation(project_id=project["id"], plant_id=plant, capture_id=capture,
                                            job_id=None, captured_at=when, trait="internode_lengths",
                                            element=element, value=0.02 + 0.001 * element + 0.003 * d, unit="m"))
    return {"other": other_plant, "days": days, "truth": truth}


def test_time_series_json_and_csv(client, project, sessions):
    headers, base = project["owner"].headers, f"{API}/projects/{project['id']}"
    made = _observations(sessions, project, client)
    one = client.get(f"{base}/plants/{project['plant']}/series", params={"trait": "plant_height"},
                     headers=headers).json()
    assert len(one["series"]) == 1
    series = one["series"][0]
    assert (series["plant_code"], series["trait"], series["unit"]) == ("10-53", "plant_height", "m")
    assert [p["captured_at"] for p in series["points"]] == made["days"]
    assert [p["value"] for p in series["points"]] == [made["truth"][(project["plant"], "plant_height", 0, d)]
                                                       for d in range(3)]
    window = client.get(f"{base}/plants/{project['plant']}/series", headers=headers,
                        params={"trait": "plant_height", "from": "2026-05-05T00:00:00Z",
                                "to": "2026-05-10T00:00:00+00:00"}).json()
    assert [p["captured_at"] for p in window["series"][0]["points"]] == [made["days"][1]]
    lists = client.get(f"{base}/plants/{project['plant']}/series", params={"trait": "internode_lengths"},
                       headers=headers).json()["series"]
    assert [s["element"] for s in lists] == [0, 1] and all(len(s["points"]) == 3 for s in lists)

    everything = client.get(f"{base}/series", headers=headers).json()["series"]
    assert len(everything) == 2 * 3  # two plants × (height + two internodes)
    text = client.get(f"{base}/series", params={"format": "csv", "trait": "plant_height"}, headers=headers)
    assert text.status_code == 200 and text.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(text.text)))
    assert len(rows) == 6 and {r["plant_code"] for r in rows} == {"10-53", "10-54"}
    assert {float(r["value"]) for r in rows} == {v for k, v in made["truth"].items() if k[1] == "plant_height"}
    by_accept = client.get(f"{base}/series", params={"plant_id": made["other"]},
                           headers={**headers, "Accept": "text/csv"})
    assert by_accept.headers["content-type"].startswith("text/csv")
    assert len(list(csv.DictReader(io.StringIO(by_accept.text)))) == 9

    typo = client.get(f"{base}/series", params={"trait": "plant_heigth"}, headers=headers)
    assert typo.status_code == 422 and "plant_heigth" in typo.json()["error"]["message"]
    backwards = client.get(f"{base}/series", params={"from": "2026-06-01T00:00:00Z", "to": "2026-05-01T00:00:00Z"},
                           headers=headers)
    assert backwards.status_code == 422
    assert client.get(f"{base}/series", params={"format": "xml"}, headers=headers).status_code == 422


def _cloud_capture(client, headers: dict, name: str) -> tuple[int, int]:
    """A project ``name`` with one plant and a capture holding a tiny uploaded cloud: (project id, capture id)."""
    project = client.post(f"{API}/projects", json={"name": name}, headers=headers).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1"}, headers=headers).json()["id"]
    capture = client.post(f"{API}/projects/{project}/captures", headers=headers, json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
    client.post(f"{API}/projects/{project}/captures/{capture}/cloud", headers=headers,
                files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0, 0, 1), (1, 0, 0)])))])
    return project, capture


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_a_job_that_cannot_be_queued_fails_with_a_hint_and_503(settings, accounts, sessions):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from phenomvs_api.app import create_app

    down = replace(settings, broker_url="redis://127.0.0.1:1/0")  # nothing listens on port 1
    with TestClient(create_app(down), raise_server_exceptions=False) as client:
        owner = accounts.user()
        h = owner.headers
        project, capture = _cloud_capture(client, h, "no broker")
        response = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=h)
        assert response.status_code == 503, response.text
        job_id = response.json()["error"]["detail"]["job_id"]
        job = client.get(f"{API}/projects/{project}/jobs/{job_id}", headers=h).json()
        assert job["state"] == "failed" and job["error"]["code"] == "broker_unavailable"
        assert "restart" in job["error"]["hint"]
        assert client.get("/readyz").status_code == 503


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_a_retry_after_a_503_creates_the_job_instead_of_replaying_queued(settings, accounts, sessions):
    from dataclasses import replace

    from fastapi.testclient import TestClient
    from sqlalchemy import func

    from phenomvs.store.models import IdempotencyRecord
    from phenomvs_api.app import create_app

    owner = accounts.user()
    h = owner.headers
    down = replace(settings, broker_url="redis://127.0.0.1:1/0")  # nothing listens on port 1
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        project, capture = _cloud_capture(client, h, "retry")
    keyed = {**h, "Idempotency-Key": "job-1"}
    with TestClient(create_app(down), raise_server_exceptions=False) as client:
        first = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=keyed)
        assert first.status_code == 503, first.text
        again = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=keyed)
        assert again.status_code == 503 and "idempotent-replayed" not in again.headers  # not a stale 202
    with sessions() as session:
        assert session.scalar(select(func.count()).select_from(IdempotencyRecord)) == 0
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:  # the broker is back
        retry = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=keyed)
        assert retry.status_code == 202 and "idempotent-replayed" not in retry.headers, retry.text
        assert retry.json()["state"] == "queued"
        replayed = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": capture}, headers=keyed)
        assert replayed.headers["idempotent-replayed"] == "true" and replayed.json()["id"] == retry.json()["id"]
        got = client.get(f"{API}/projects/{project}/jobs/{retry.json()['id']}", headers=h).json()
        assert got["state"] == "queued"
        failed = [first.json()["error"]["detail"]["job_id"], again.json()["error"]["detail"]["job_id"]]
        for job_id in failed:
            assert client.get(f"{API}/projects/{project}/jobs/{job_id}", headers=h).json()["state"] == "failed"


def test_cancel_of_a_running_job_whose_worker_died_ends_it_and_frees_it(client, project, sessions):
    from datetime import timedelta

    from phenomvs.store import jobs as lifecycle

    headers, base = project["owner"].headers, f"{API}/projects/{project['id']}"
    dead, live = _job(client, project), _job(client, project)
    with transaction(sessions) as session:
        assert lifecycle.claim_stage(session, dead["id"], "traits", "killed") is lifecycle.Claim.run
        assert lifecycle.claim_stage(session, live["id"], "traits", "busy") is lifecycle.Claim.run
        session.get(Job, dead["id"]).heartbeat_at = datetime.now(timezone.utc) - timedelta(minutes=5)
    canceled = client.post(f"{base}/jobs/{dead['id']}/cancel", headers=headers)
    assert canceled.status_code == 202 and canceled.json()["state"] == "canceled", canceled.text
    running = client.post(f"{base}/jobs/{live['id']}/cancel", headers=headers).json()
    assert running["state"] == "running" and running["cancel_requested"] is True  # its worker stops it
    restarted = client.post(f"{base}/jobs/{dead['id']}/restart", headers=headers)
    assert restarted.status_code == 202 and restarted.json()["state"] == "queued"
    assert client.post(f"{base}/jobs/{dead['id']}/cancel", headers=headers).json()["state"] == "canceled"
    _set(sessions, live["id"], heartbeat_at=datetime.now(timezone.utc) - timedelta(minutes=5))  # then it died
    assert client.post(f"{base}/jobs/{live['id']}/cancel", headers=headers).json()["state"] == "canceled"
    assert client.delete(f"{base}/captures/{project['cloud']}", headers=headers).status_code == 204


def test_deleting_a_capture_removes_its_jobs_artifacts_and_files(client, project, sessions, settings):
    from conftest import stored_files

    headers, base = project["owner"].headers, f"{API}/projects/{project['id']}"
    job = _job(client, project)
    _job_artifact(sessions, settings, job["id"], "traits.json", b"{}", "application/json")
    busy = client.delete(f"{base}/captures/{project['cloud']}", headers=headers)
    assert busy.status_code == 409 and "cancel" in busy.json()["error"]["message"]
    client.post(f"{base}/jobs/{job['id']}/cancel", headers=headers)
    assert client.delete(f"{base}/captures/{project['cloud']}", headers=headers).status_code == 204
    assert client.get(f"{base}/jobs/{job['id']}", headers=headers).status_code == 404
    with sessions() as session:
        assert session.scalars(select(Artifact).where(Artifact.capture_id == project["cloud"])).all() == []
    assert not any(f"/captures/{project['cloud']}/" in f or f"/jobs/{job['id']}/" in f for f in stored_files(settings))
    # The photo capture and its file are untouched; deleting the plant takes them too.
    assert any(f"/captures/{project['photos']}/" in f for f in stored_files(settings))
    assert client.delete(f"{base}/plants/{project['plant']}", headers=headers).status_code == 204
    assert stored_files(settings) == []
