"""Uploads over the API: photos (multipart, many files, groups), zips, point clouds; every bad upload is a
4xx with a clear message and leaves nothing in the database or the storage (staging included)."""

from __future__ import annotations

import hashlib
import math

import httpx
import pytest
from corpus import (
    corrupt_png,
    jpeg,
    ply_ascii,
    png,
    png_claiming,
    truncated_jpeg,
    zip_bomb,
    zip_of,
    zip_with_symlink,
)
from sqlalchemy import func, select

from conftest import stored_files
from phenomvs.store.models import Artifact

API = "/api/v1"


@pytest.fixture
def capture(client, accounts):
    """A member, a project, a plant and two captures (photos, cloud): (account, project id, photos id, cloud id)."""
    owner = accounts.user()
    project = client.post(f"{API}/projects", json={"name": "uploads"}, headers=owner.headers).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=owner.headers).json()["id"]
    ids = [client.post(f"{API}/projects/{project}/captures", headers=owner.headers,
                       json={"plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": source}).json()["id"]
           for source in ("photos", "cloud")]
    return owner, project, ids[0], ids[1]


def _artifacts(sessions) -> int:
    with sessions() as session:
        return session.scalar(select(func.count()).select_from(Artifact))


def _refused(response, status: int, code: str, sessions, settings, words: str | None = None) -> dict:
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] == code, error
    if words:
        assert words.lower() in error["message"].lower(), error["message"]
    assert _artifacts(sessions) == 0, "a refused upload left rows"
    assert stored_files(settings) == [], "a refused upload left files"
    return error


def test_many_photos_in_one_request_with_groups(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    files = [("files", ("upper/a.jpg", jpeg())), ("files", ("upper/b.jpg", jpeg(color=(1, 2, 3)))),
             ("files", ("really-a-png.jpg", png()))]
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", files=files,
                           data={"group": "lower"}, headers=owner.headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["capture"]["groups"] == {"upper": 2, "lower": 1}
    by_name = {a["name"]: a for a in body["added"]}
    assert set(by_name) == {"upper/a.jpg", "upper/b.jpg", "lower/really-a-png.jpg"}
    assert by_name["lower/really-a-png.jpg"]["media_type"] == "image/png"  # content wins over the name
    assert by_name["upper/a.jpg"]["sha256"] == hashlib.sha256(jpeg()).hexdigest()
    downloaded = client.get(by_name["upper/a.jpg"]["url"], headers=owner.headers)
    assert downloaded.content == jpeg()
    assert not any(f.startswith("tmp/") for f in stored_files(settings))
    # A second upload adds to the groups; a name already there is a conflict and stores nothing more.
    more = client.post(f"{API}/projects/{project}/captures/{photos}/photos", headers=owner.headers,
                       files=[("files", ("upper/c.jpg", jpeg()))])
    assert more.json()["capture"]["groups"] == {"upper": 3, "lower": 1}
    again = client.post(f"{API}/projects/{project}/captures/{photos}/photos", headers=owner.headers,
                        files=[("files", ("upper/d.jpg", jpeg())), ("files", ("upper/a.jpg", jpeg()))])
    assert again.status_code == 409 and "upper/a.jpg" in again.json()["error"]["message"]
    assert _artifacts(sessions) == 4 and len(stored_files(settings)) == 4


def test_zip_of_photos_as_a_part_and_as_a_raw_body(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    archive = zip_of([("plant/upper/a.jpg", jpeg()), ("plant/lower/b.jpg", jpeg()), ("__MACOSX/._a.jpg", b"x")])
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", headers=owner.headers,
                           files=[("files", ("set.zip", archive))])
    assert response.status_code == 201, response.text
    assert response.json()["capture"]["groups"] == {"upper": 1, "lower": 1}
    assert response.json()["skipped"] == ["set.zip:__MACOSX/._a.jpg"]
    raw = client.post(f"{API}/projects/{project}/captures/{photos}/photos", params={"filename": "more.zip"},
                      content=zip_of([("side/c.jpg", jpeg())]),
                      headers={**owner.headers, "Content-Type": "application/zip"})
    assert raw.status_code == 201, raw.text
    assert [a["name"] for a in raw.json()["added"]] == ["side/c.jpg"]
    assert _artifacts(sessions) == 3 and len(stored_files(settings)) == 3


BAD_PHOTOS = [
    ("truncated jpeg", [("files", ("a.jpg", truncated_jpeg()))], 422, "corrupt_image", "truncated"),
    ("corrupt png", [("files", ("a.png", corrupt_png()))], 422, "corrupt_image", "a.png"),
    ("png claiming 100k x 100k", [("files", ("big.png", png_claiming(100_000, 100_000)))], 422, "image_too_large",
     "pixels"),
    ("pdf named jpg", [("files", ("a.jpg", b"%PDF-1.4 hello"))], 415, "unsupported_media_type", "pdf"),
    ("empty file", [("files", ("a.jpg", b""))], 422, "empty_file", "empty"),
    ("zip with ..", [("files", ("z.zip", zip_of([("../../evil.jpg", jpeg())])))], 422, "unsafe_path", ".."),
    ("zip with absolute path", [("files", ("z.zip", zip_of([("/tmp/evil.jpg", jpeg())])))], 422, "unsafe_path",
     "absolute"),
    ("zip with a symlink", [("files", ("z.zip", zip_with_symlink()))], 422, "zip_link", "link"),
    ("zip bomb", [("files", ("z.zip", zip_bomb()))], 422, "zip_bomb", "zip bomb"),
    ("zip with too many entries", [("files", ("z.zip", zip_of([(f"a{i}.jpg", jpeg()) for i in range(13)])))],
     422, "zip_too_many_entries", "more than 12"),
    ("zip in a zip", [("files", ("z.zip", zip_of([("in.zip", zip_of([("a.jpg", jpeg())]))], compression=0)))],
     422, "zip_nested", "nested"),
    ("zip of a non-image", [("files", ("z.zip", zip_of([("notes.txt", b"hello")])))], 415, "unsupported_media_type",
     "notes.txt"),
    ("a good file then a bad one", [("files", ("upper/a.jpg", jpeg())), ("files", ("upper/b.jpg", truncated_jpeg()))],
     422, "corrupt_image", "b.jpg"),
    ("the same name twice", [("files", ("upper/a.jpg", jpeg())), ("files", ("upper/a.jpg", jpeg()))], 422,
     "duplicate_name", "twice"),
    ("path traversal in a file name", [("files", ("../../a.jpg", jpeg()))], 422, "unsafe_path", ".."),
    ("a bad group", [("files", ("bad group!/a.jpg", jpeg()))], 422, "bad_group", "group"),
]


# The content checks do not depend on the database: every case runs on SQLite; the all-or-nothing
# rollback, which does, runs on both (the "good file then a bad one" case and the cloud cases below).
SQLITE_ONLY = pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)


@SQLITE_ONLY
@pytest.mark.parametrize("files, status, code, words", [case[1:] for case in BAD_PHOTOS],
                         ids=[case[0] for case in BAD_PHOTOS])
def test_bad_photo_uploads_are_refused_and_leave_nothing(client, capture, sessions, settings, files, status, code,
                                                         words):
    owner, project, photos, _ = capture
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", files=files, headers=owner.headers)
    _refused(response, status, code, sessions, settings, words)
    assert client.get(f"{API}/projects/{project}/captures/{photos}",
                      headers=owner.headers).json()["groups"] == {}


def test_a_good_photo_then_a_bad_one_stores_neither(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    files = [("files", ("upper/a.jpg", jpeg())), ("files", ("upper/b.jpg", truncated_jpeg()))]
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", files=files, headers=owner.headers)
    _refused(response, 422, "corrupt_image", sessions, settings, "upper/b.jpg")


def test_zero_images_is_refused(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    only_a_field = (b'--b\r\nContent-Disposition: form-data; name="group"\r\n\r\nupper\r\n--b--\r\n')
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", content=only_a_field,
                           headers={**owner.headers, "Content-Type": "multipart/form-data; boundary=b"})
    _refused(response, 422, "no_images", sessions, settings, "no images")


def test_a_body_over_the_cap_is_refused_by_its_length_before_reading(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    big = jpeg() + b"\x00" * (settings.max_upload_bytes + 1)
    response = client.post(f"{API}/projects/{project}/captures/{photos}/photos", files=[("files", ("a.jpg", big))],
                           headers=owner.headers)
    _refused(response, 413, "too_large", sessions, settings, "limit")


@pytest.fixture
def anyio_backend():
    return "asyncio"


@pytest.mark.anyio
async def test_a_chunked_body_over_the_cap_is_refused_while_it_streams(app, capture, sessions, settings):
    """No Content-Length: the API must stop reading at the cap, not after the whole body arrived."""
    owner, project, photos, _ = capture
    chunk = b"\x00" * (256 * 1024)
    total_chunks = 4 * settings.max_upload_bytes // len(chunk)  # four times the cap
    sent = 0

    async def body():
        nonlocal sent
        yield (b'--b\r\nContent-Disposition: form-data; name="files"; filename="a.jpg"\r\n'
               b"Content-Type: image/jpeg\r\n\r\n" + jpeg())
        for _ in range(total_chunks):
            sent += 1
            yield chunk
        yield b"\r\n--b--\r\n"

    # The `capture` fixture's TestClient has run the app's start-up; ASGITransport streams the body chunk
    # by chunk (TestClient would read it whole first).
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as http:
        response = await http.post(f"{API}/projects/{project}/captures/{photos}/photos", content=body(),
                                   headers={**owner.headers, "Content-Type": "multipart/form-data; boundary=b"})
    assert response.status_code == 413, response.text
    assert sent <= settings.max_upload_bytes // len(chunk) + 2, f"read {sent} of {total_chunks} chunks"
    assert _artifacts(sessions) == 0 and stored_files(settings) == []


def test_upload_to_another_kind_of_capture_is_409(client, capture, sessions, settings):
    owner, project, photos, cloud = capture
    response = client.post(f"{API}/projects/{project}/captures/{cloud}/photos", headers=owner.headers,
                           files=[("files", ("a.jpg", jpeg()))])
    _refused(response, 409, "conflict", sessions, settings, "cloud")


def test_idempotent_upload_is_stored_once(client, capture, sessions, settings):
    owner, project, photos, _ = capture
    headers = {**owner.headers, "Idempotency-Key": "upload-1"}
    url = f"{API}/projects/{project}/captures/{photos}/photos"
    files = [("files", ("upper/a.jpg", jpeg()))]
    first = client.post(url, files=files, headers=headers)
    again = client.post(url, files=files, headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json() and again.headers["idempotent-replayed"] == "true"
    assert _artifacts(sessions) == 1 and len(stored_files(settings)) == 1
    other = client.post(url, files=[("files", ("upper/b.jpg", jpeg()))], headers=headers)
    assert other.status_code == 422 and other.json()["error"]["code"] == "idempotency_key_reused"
    assert _artifacts(sessions) == 1 and len(stored_files(settings)) == 1


GOOD_POINTS = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.2), (0.0, 0.1, 0.4)]


def test_cloud_upload(client, capture, sessions, settings):
    owner, project, _, cloud = capture
    url = f"{API}/projects/{project}/captures/{cloud}/cloud"
    response = client.post(url, files=[("file", ("plant.ply", ply_ascii(GOOD_POINTS)))], headers=owner.headers)
    assert response.status_code == 201, response.text
    added = response.json()["added"]
    assert [(a["name"], a["kind"], a["media_type"]) for a in added] == [("plant.ply", "cloud", "application/ply")]
    second = client.post(url, files=[("file", ("other.ply", ply_ascii(GOOD_POINTS)))], headers=owner.headers)
    assert second.status_code == 409 and _artifacts(sessions) == 1


BAD_CLOUDS = [
    ("lying header", "plant.ply", ply_ascii(GOOD_POINTS, claimed=1000), 422, "invalid_cloud", "plant.ply"),
    ("only NaN points", "plant.ply", ply_ascii([(math.nan, math.nan, math.nan)] * 3), 422, "invalid_cloud", "finite"),
    ("an image named .ply", "plant.ply", jpeg(), 415, "unsupported_media_type", "image"),
    ("unknown suffix", "plant.obj", b"v 0 0 0\n", 415, "unsupported_media_type", "point-cloud"),
    ("binary PLY cut short", "plant.ply",
     b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\x00" * 40, 422, "invalid_cloud", "plant.ply"),
]


@SQLITE_ONLY
@pytest.mark.parametrize("name, data, status, code, words", [c[1:] for c in BAD_CLOUDS], ids=[c[0] for c in BAD_CLOUDS])
def test_bad_clouds_are_refused_and_leave_nothing(client, capture, sessions, settings, name, data, status, code, words):
    owner, project, _, cloud = capture
    response = client.post(f"{API}/projects/{project}/captures/{cloud}/cloud", files=[("file", (name, data))],
                           headers=owner.headers)
    error = _refused(response, status, code, sessions, settings, words)
    assert str(settings.storage_dir) not in error["message"], "the message leaks a server path"


def test_two_clouds_in_one_request_are_refused(client, capture, sessions, settings):
    owner, project, _, cloud = capture
    response = client.post(f"{API}/projects/{project}/captures/{cloud}/cloud", headers=owner.headers,
                           files=[("file", ("a.ply", ply_ascii(GOOD_POINTS))), ("file", ("b.ply", ply_ascii(GOOD_POINTS)))])
    _refused(response, 422, "one_cloud", sessions, settings, "exactly one")
