"""Storage used per project, quotas refused with a clear message, and the retention policy's sweep."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import pytest
from corpus import jpeg, ply_ascii
from sqlalchemy import select

from phenomvs.store.db import transaction
from phenomvs.store.models import Artifact, Capture, Job, JobState, Observation
from phenomvs.store.retention import sweep
from phenomvs.store.storage import LocalStorage

API = "/api/v1"
NOW = datetime(2026, 6, 1, 12, tzinfo=timezone.utc)


@pytest.fixture
def lab(client, accounts):
    owner = accounts.user()
    project = client.post(f"{API}/projects", json={"name": "retention"}, headers=owner.headers).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=owner.headers).json()["id"]

    def photo_capture(n_photos: int = 3, day: int = 1) -> int:
        capture = client.post(f"{API}/projects/{project}/captures", headers=owner.headers, json={
            "plant_id": plant, "captured_at": f"2026-05-{day:02d}T09:00:00Z", "source": "photos"}).json()["id"]
        files = [("files", (f"upper/{i}.jpg", jpeg(color=(day, 100 + i, 40)))) for i in range(n_photos)]
        answer = client.post(f"{API}/projects/{project}/captures/{capture}/photos", headers=owner.headers, files=files)
        assert answer.status_code == 201, answer.text
        return capture

    return {"owner": owner, "project": project, "plant": plant, "photo_capture": photo_capture}


def _storage(client, lab) -> dict:
    answer = client.get(f"{API}/projects/{lab['project']}/storage", headers=lab["owner"].headers)
    assert answer.status_code == 200, answer.text
    return answer.json()


def _finished_job(sessions, settings, project: int, capture: int, state: JobState, days_ago: float,
                  intermediate: bytes = b"depth" * 1000, observed: bool = True) -> int:
    """A job on ``capture`` as the worker leaves it: a recorded output (cloud.ply, an observation) and an
    intermediate file nobody recorded (a depth map) in its working folder."""
    storage = LocalStorage(settings.storage_dir)
    with transaction(sessions) as session:
        job = Job(project_id=project, capture_id=capture, stages=["reconstruct", "traits"], options={}, state=state,
                  finished_at=NOW - timedelta(days=days_ago) if state.finished else None)
        session.add(job)
        session.flush()
        folder = f"projects/{project}/jobs/{job.id}"
        stored = storage.put_stream(f"{folder}/reconstruct/cloud.ply", [ply_ascii([(0, 0, 0), (0, 0, 1)])])
        session.add(Artifact(project_id=project, capture_id=capture, job_id=job.id, stage="reconstruct",
                             kind="cloud", name="cloud.ply", path=f"{folder}/reconstruct/cloud.ply",
                             media_type="application/ply", size=stored.size, sha256=stored.sha256))
        storage.put_stream(f"{folder}/reconstruct/dense/stereo/depth_maps/a.bin", [intermediate])
        if observed:
            session.add(Observation(project_id=project, plant_id=session.get(Capture, capture).plant_id,
                                    capture_id=capture, job_id=job.id, captured_at=NOW, trait="plant_height",
                                    element=0, value=0.5, unit="m"))
        return job.id


def test_storage_reports_what_the_project_holds(client, lab):
    empty = _storage(client, lab)
    assert empty["bytes"] == 0 and empty["files"] == 0 and empty["quota_bytes"] is None
    lab["photo_capture"](n_photos=3)
    used = _storage(client, lab)
    assert used["files"] == 3 and used["by_kind"]["photo"]["files"] == 3
    assert used["bytes"] == used["by_kind"]["photo"]["bytes"] > 0


def test_a_quota_refuses_the_upload_that_would_pass_it_and_stores_nothing(client, lab, accounts, settings):
    lab["photo_capture"](n_photos=2)
    used = _storage(client, lab)["bytes"]
    admin = lab["owner"].headers
    url = f"{API}/projects/{lab['project']}/quota"
    # The project's own admin may not raise its quota; a superuser may set it.
    assert client.put(url, json={"quota_bytes": 10**9}, headers=admin).status_code == 403
    superuser = accounts.admin  # the first-start admin is a superuser
    answer = client.put(url, json={"quota_bytes": used + 1000}, headers=superuser.headers)
    assert answer.status_code == 200 and answer.json()["quota_bytes"] == used + 1000

    capture = client.post(f"{API}/projects/{lab['project']}/captures", headers=admin, json={
        "plant_id": lab["plant"], "captured_at": "2026-05-20T09:00:00Z", "source": "photos"}).json()["id"]
    files = [("files", (f"upper/{i}.jpg", jpeg(color=(90, i, 40)))) for i in range(2)]
    refused = client.post(f"{API}/projects/{lab['project']}/captures/{capture}/photos", headers=admin, files=files)
    assert refused.status_code == 413, refused.text
    error = refused.json()["error"]
    assert error["code"] == "quota_exceeded" and "quota" in error["message"] and "superuser" in error["message"]
    assert _storage(client, lab)["bytes"] == used  # nothing of it was stored
    chunked = client.post(f"{API}/projects/{lab['project']}/captures/{capture}/uploads", headers=admin, json={
        "files": [{"name": "upper/big.jpg", "size": 5000, "sha256": "0" * 64}], "part_size": 1 << 20})
    assert chunked.status_code == 413 and chunked.json()["error"]["code"] == "quota_exceeded", chunked.text

    assert client.put(url, json={"quota_bytes": None}, headers=superuser.headers).status_code == 200
    again = client.post(f"{API}/projects/{lab['project']}/captures/{capture}/photos", headers=admin, files=files)
    assert again.status_code == 201, again.text


def test_retention_deletes_old_photos_and_intermediates_and_keeps_results(client, lab, sessions, settings):
    admin = lab["owner"].headers
    policy = client.patch(f"{API}/projects/{lab['project']}", headers=admin,
                          json={"photo_retention_days": 7, "intermediate_retention_days": 3})
    assert policy.status_code == 200 and policy.json()["photo_retention_days"] == 7, policy.text
    old, recent, busy, failed = (lab["photo_capture"](day=d) for d in (1, 2, 3, 4))
    project = lab["project"]
    old_job = _finished_job(sessions, settings, project, old, JobState.succeeded, days_ago=8)
    recent_job = _finished_job(sessions, settings, project, recent, JobState.succeeded, days_ago=2)
    _finished_job(sessions, settings, project, busy, JobState.succeeded, days_ago=30)
    _finished_job(sessions, settings, project, busy, JobState.running, days_ago=0, observed=False)  # a rerun
    _finished_job(sessions, settings, project, failed, JobState.failed, days_ago=30)
    before = _storage(client, lab)
    storage = LocalStorage(settings.storage_dir)

    report = sweep(sessions, storage, now=NOW)

    assert (report.photo_captures, report.photos) == (1, 3)
    # Intermediates of the succeeded jobs finished 3 days ago or more: the old capture's and the busy one's first.
    assert report.jobs == 2 and report.intermediate_files == 2
    with sessions() as session:
        photos = {c: len(session.scalars(select(Artifact).where(Artifact.capture_id == c, Artifact.job_id.is_(None),
                                                                Artifact.kind == "photo")).all())
                  for c in (old, recent, busy, failed)}
        assert photos == {old: 0, recent: 3, busy: 3, failed: 3}
        assert session.get(Capture, old).photos_deleted_at is not None
        kept = session.scalars(select(Artifact).where(Artifact.job_id == old_job)).all()
        assert [a.name for a in kept] == ["cloud.ply"] and storage.exists(kept[0].path)
        assert session.scalar(select(Observation.value).where(Observation.job_id == old_job)) == 0.5
    assert not storage.exists(f"projects/{project}/jobs/{old_job}/reconstruct/dense/stereo/depth_maps/a.bin")
    assert storage.exists(f"projects/{project}/jobs/{recent_job}/reconstruct/dense/stereo/depth_maps/a.bin")
    after = _storage(client, lab)
    assert after["bytes"] == before["bytes"] - report.photo_bytes

    # A second sweep finds nothing more; a reconstruction of the purged capture is refused, saying why.
    assert sweep(sessions, storage, now=NOW).photos == 0
    rerun = client.post(f"{API}/projects/{project}/jobs", headers=admin, json={"capture_id": old})
    assert rerun.status_code == 409 and "retention policy" in rerun.json()["error"]["message"], rerun.text


def test_retention_days_are_checked(client, lab):
    answer = client.patch(f"{API}/projects/{lab['project']}", headers=lab["owner"].headers,
                          json={"photo_retention_days": -1})
    assert answer.status_code == 422


def test_a_file_past_2_gib_is_recorded_and_counted(client, lab, sessions):
    """Artifact sizes are 64-bit: a 3 GiB cloud (a large photo set's zip, a dense cloud) fits the row."""
    capture = lab["photo_capture"](n_photos=1)
    big = 3 * 2**30
    with transaction(sessions) as session:
        session.add(Artifact(project_id=lab["project"], capture_id=capture, job_id=None, kind="cloud",
                             name="huge.ply", path="projects/x/huge.ply", media_type="application/ply", size=big,
                             sha256="0" * 64))
    used = _storage(client, lab)
    assert used["by_kind"]["cloud"]["bytes"] == big and used["bytes"] > big
