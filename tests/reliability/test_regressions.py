"""Fast tests that keep fixed what the suite found (the slow trials find them again, these pin them):
an id past Postgres' integer range was a 500; the 400 of a bad cursor or a malformed body and the media
types of artifact downloads were not in the OpenAPI description; the queued-message grace of the orphan
sweep could not be shortened."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from reliability.conftest import admin_key, small_settings

API = "/api/v1"


@pytest.fixture(scope="module")
def pg_client(pg_url, tmp_path_factory):
    from phenomvs_api.app import create_app

    key = admin_key(pg_url)
    with TestClient(create_app(small_settings(tmp_path_factory.mktemp("regress"), pg_url)),
                    raise_server_exceptions=False) as client:
        project = client.post(f"{API}/projects", json={"name": "regressions"}, headers=key.headers).json()["id"]
        yield client, key.headers, project


@pytest.mark.parametrize("path", [f"{API}/projects/{2**40}", f"{API}/projects/{{project}}/plants/{2**63 - 1}",
                                  f"{API}/keys/{2**35}"])
def test_an_id_past_the_integer_range_is_422_not_500(pg_client, path):
    client, headers, project = pg_client
    method = client.delete if path.startswith(f"{API}/keys") else client.get
    response = method(path.format(project=project), headers=headers)
    assert response.status_code == 422, response.text
    assert response.json()["error"]["code"] == "out_of_range" and "out of range" in response.json()["error"]["message"]


def test_every_route_documents_400_and_downloads_document_any_media_type(pg_client):
    client, _, _ = pg_client
    spec = client.get(f"{API}/openapi.json").json()
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            names = {p["name"] for p in operation.get("parameters", [])}
            if path.startswith(API) and ("cursor" in names or "requestBody" in operation) and "brapi" not in path:
                assert "400" in operation["responses"], f"{method.upper()} {path} does not document 400"
    download = spec["paths"][f"{API}/projects/{{project_id}}/artifacts/{{artifact_id}}/content"]["get"]
    assert "*/*" in download["responses"]["200"]["content"]


def test_a_malformed_cursor_is_a_documented_400(pg_client):
    client, headers, _ = pg_client
    response = client.get(f"{API}/projects", params={"cursor": "%%%"}, headers=headers)
    assert response.status_code == 400 and "cursor" in response.json()["error"]["message"]


def test_the_queued_grace_of_the_orphan_sweep_comes_from_the_environment(monkeypatch, tmp_path):
    from phenomvs.store.runner import Runner
    from phenomvs.store.settings import ServiceSettings

    monkeypatch.setenv("PHENOMVS_STATE_DIR", str(tmp_path))
    assert Runner(ServiceSettings.from_env(), worker="t").queued_grace_s == 60.0
    monkeypatch.setenv("PHENOMVS_QUEUED_GRACE_S", "4")
    monkeypatch.setenv("PHENOMVS_STALE_AFTER_S", "6")
    runner = Runner(ServiceSettings.from_env(), worker="t")
    assert (runner.queued_grace_s, runner.stale_after_s) == (4.0, 6.0)
    monkeypatch.setenv("PHENOMVS_QUEUED_GRACE_S", "soon")
    with pytest.raises(ValueError, match="PHENOMVS_QUEUED_GRACE_S must be a number of seconds"):
        ServiceSettings.from_env()
