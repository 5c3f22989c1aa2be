"""Every request of the hostile corpus gets a 4xx whose one-line message says what is wrong, the service
keeps serving, and nothing of it is left: the rows of every table and the files under the storage root
(staging included) are counted before and after each one. On the real Postgres."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from reliability.conftest import admin_key, row_counts, small_settings, stored_files
from reliability.corpus import hostile_corpus, jpeg

API = "/api/v1"
CORPUS = hostile_corpus()


@pytest.fixture(scope="module")
def world(pg_url, tmp_path_factory):
    """The app on Postgres with a project, a plant, a photo capture and a cloud capture."""
    from phenomvs_api.app import create_app

    settings = small_settings(tmp_path_factory.mktemp("hostile"), pg_url)
    key = admin_key(pg_url)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        h = key.headers
        project = client.post(f"{API}/projects", json={"name": "hostile"}, headers=h).json()["id"]
        plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
        photos, cloud = (client.post(f"{API}/projects/{project}/captures", headers=h, json={
            "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": source}).json()["id"]
            for source in ("photos", "cloud"))
        urls = {"photos": f"{API}/projects/{project}/captures/{photos}/photos",
                "cloud": f"{API}/projects/{project}/captures/{cloud}/cloud",
                "readings": f"{API}/projects/{project}/environment/readings",
                "projects": f"{API}/projects"}
        yield {"client": client, "settings": settings, "headers": h, "urls": urls, "url": pg_url,
               "capture": f"{API}/projects/{project}/captures/{photos}"}


def test_the_corpus_has_every_kind_the_issue_lists():
    names = " | ".join(c.name.lower() for c in CORPUS)
    assert len(CORPUS) >= 30
    for kind in ("bomb, deep", "bomb, wide", "..", "absolute", "symlink", "zip inside a zip", "truncated jpeg",
                 "corrupt png", "truncated tiff", "100k x 100k", "named .jpg", "empty file", "0 images",
                 "lying header", "nan", "infinite", "binary ply cut", "bad dates", "bad units", "oversized",
                 "deeply nested", "unicode"):
        assert kind in names, f"the corpus lacks {kind!r}"


@pytest.mark.parametrize("case", CORPUS, ids=[c.name for c in CORPUS])
def test_hostile_request_is_refused_clearly_and_leaves_nothing(world, case):
    client, settings = world["client"], world["settings"]
    rows, files = row_counts(world["url"]), stored_files(settings.storage_dir)
    groups = client.get(world["capture"], headers=world["headers"]).json()["groups"]
    headers = dict(world["headers"])
    if case.content_type:
        headers["Content-Type"] = case.content_type
    response = client.post(world["urls"][case.target], files=case.files, content=case.content, params=case.params,
                           headers=headers)
    assert response.status_code == case.status, f"{response.status_code}: {response.text[:300]}"
    error = response.json()["error"]
    assert error["code"] and "\n" not in error["message"] and len(error["message"]) < 400, error
    assert case.words.lower() in error["message"].lower(), error["message"]
    assert str(settings.storage_dir) not in error["message"], "the message leaks a server path"
    assert row_counts(world["url"]) == rows, "a refused request left rows"
    assert stored_files(settings.storage_dir) == files, "a refused request left files"
    # Still serving, reads and writes alike.
    assert client.get("/healthz").status_code == 200
    assert client.get(world["capture"], headers=world["headers"]).json()["groups"] == groups


def test_after_the_whole_corpus_a_good_upload_still_works(world):
    """Runs last in this module: the refusals above changed nothing a good upload depends on."""
    client = world["client"]
    response = client.post(world["urls"]["photos"], headers=world["headers"],
                           files=[("files", ("upper/a.jpg", jpeg()))])
    assert response.status_code == 201, response.text
    assert client.get(world["capture"], headers=world["headers"]).json()["groups"] == {"upper": 1}
