"""A rig capture through the service: photos of calibrated cameras uploaded over the API, a job with the
``reconstruct.rig`` option, the reconstruct and traits stages run by the worker's runner, traits against the
twin's truth; a bad rig is refused when the job is created."""

from __future__ import annotations

import copy

import pytest

from phenomvs.rig.io import read_rig, rig_to_dict
from phenomvs.store.runner import Runner

API = "/api/v1"


@pytest.fixture(scope="module")
def rig_capture(rig_twin):
    twin, capture = rig_twin
    return twin, capture, rig_to_dict(read_rig(capture.rig_path))


def _photo_capture(client, owner, capture) -> tuple[int, int]:
    project = client.post(f"{API}/projects", json={"name": "rig"}, headers=owner.headers).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=owner.headers).json()["id"]
    capture_id = client.post(f"{API}/projects/{project}/captures", headers=owner.headers, json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]
    files = [("files", (f"cabinet/{p.name}", p.read_bytes(), "image/png")) for p in sorted(capture.image_dir.iterdir())]
    upload = client.post(f"{API}/projects/{project}/captures/{capture_id}/photos", headers=owner.headers, files=files)
    assert upload.status_code == 201, upload.text
    return project, capture_id


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_a_rig_job_reconstructs_with_the_given_cameras_and_measures_the_plant(client, accounts, settings,
                                                                                rig_capture):
    twin, capture, rig = rig_capture
    owner = accounts.user()
    project, capture_id = _photo_capture(client, owner, capture)
    created = client.post(f"{API}/projects/{project}/jobs", headers=owner.headers, json={
        "capture_id": capture_id, "options": {"reconstruct": {"rig": rig, "rig_voxel_mm": 6}}})
    assert created.status_code == 202, created.text
    job_id = created.json()["id"]
    assert [s["name"] for s in created.json()["stages"]] == ["reconstruct", "traits"]

    runner = Runner(settings, worker="test")
    runner.run(job_id, "reconstruct")
    runner.run(job_id, "traits")
    job = client.get(f"{API}/projects/{project}/jobs/{job_id}", headers=owner.headers).json()
    assert job["state"] == "succeeded", (job["error"], job["log"][-3:])
    artifacts = client.get(f"{API}/projects/{project}/captures/{capture_id}/artifacts", params={"jobs": "true"},
                           headers=owner.headers).json()["items"]
    assert {"cloud.ply", "cloud_without_pole.ply", "rig.yaml", "report.json", "plant.ply", "traits.json"} <= {
        a["name"] for a in artifacts}
    traits = client.get(f"{API}/projects/{project}/jobs/{job_id}/traits", headers=owner.headers).json()
    # The bars of the core rig-twin test (tests/test_rig_twin.py) at the same 6 mm voxel and 240 x 320 photos.
    for name in ("plant_height", "plant_width", "plant_depth"):
        assert traits[name] == pytest.approx(twin.truth[name], rel=0.08), name


def _rotation_not_a_rotation(rig: dict) -> dict:
    bad = copy.deepcopy(rig)
    camera = bad["cameras"][0]
    key = next(k for k in ("rotation", "R", "world_to_camera") if k in camera)
    camera[key][0] = [2.0 * v for v in camera[key][0]]
    return bad


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize("make_bad, words", [
    (lambda rig: {"format": "something else"}, "not a PhenoMVS rig file"),
    (lambda rig: {**rig, "cameras": [{"name": "cam00"}]}, "rig"),
    (_rotation_not_a_rotation, "rotation"),
    (lambda rig: "cameras.yaml", "valid dictionary"),
])
def test_a_bad_rig_is_refused_when_the_job_is_created(client, accounts, rig_capture, make_bad, words):
    _, capture, rig = rig_capture
    owner = accounts.user()
    project, capture_id = _photo_capture(client, owner, capture)
    answer = client.post(f"{API}/projects/{project}/jobs", headers=owner.headers, json={
        "capture_id": capture_id, "options": {"reconstruct": {"rig": make_bad(rig)}}})
    assert answer.status_code == 422, answer.text
    message = answer.json()["error"]["message"]
    assert "reconstruct.rig" in message and words in message, message
    jobs = client.get(f"{API}/projects/{project}/jobs", headers=owner.headers).json()["items"]
    assert jobs == []
