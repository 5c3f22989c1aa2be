"""API: projects, members, plants, captures, keys and users; pagination, idempotency, errors, health,
metrics and the OpenAPI description. Every test runs on SQLite and on Postgres."""

from __future__ import annotations

import pytest

API = "/api/v1"


def _project(client, account, name="season 1") -> int:
    response = client.post(f"{API}/projects", json={"name": name}, headers=account.headers)
    assert response.status_code == 201, response.text
    return response.json()["id"]


def _error(response, status: int, code: str | None = None) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "detail"}
    assert body["error"]["message"] and "Traceback" not in response.text
    if code:
        assert body["error"]["code"] == code
    return body["error"]


def test_health_needs_no_key_and_readiness_checks_everything(client):
    assert client.get("/healthz").json()["status"] == "ok"
    ready = client.get("/readyz")
    assert ready.status_code == 200, ready.text
    assert set(ready.json()["checks"]) == {"database", "broker", "storage"}
    assert client.get(f"{API}/healthz").status_code == 200


def test_readiness_is_503_and_requests_503_when_the_database_is_down(settings):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from phenomvs_api.app import create_app

    # Nothing listens on port 1: the database "is down".
    app = create_app(replace(settings, database_url="postgresql+psycopg://root@127.0.0.1:1/none?connect_timeout=2"))
    with TestClient(app, raise_server_exceptions=False) as client:
        response = client.get("/readyz")
        assert response.status_code == 503
        assert response.json()["checks"]["database"]["ok"] is False
        assert response.json()["checks"]["storage"]["ok"] is True
        _error(client.get(f"{API}/projects", headers={"Authorization": "Bearer pmv_000000000000_" + "a" * 43}), 503,
               "unavailable")


def test_project_lifecycle_and_roles(client, accounts):
    owner = accounts.user()
    project_id = _project(client, owner)
    got = client.get(f"{API}/projects/{project_id}", headers=owner.headers).json()
    assert got["role"] == "admin" and got["name"] == "season 1"

    viewer = accounts.user()
    response = client.put(f"{API}/projects/{project_id}/members/{viewer.user_id}", json={"role": "viewer"},
                          headers=owner.headers)
    assert response.status_code == 200 and response.json()["role"] == "viewer"
    assert client.get(f"{API}/projects/{project_id}", headers=viewer.headers).json()["role"] == "viewer"
    _error(client.patch(f"{API}/projects/{project_id}", json={"description": "x"}, headers=viewer.headers), 403,
           "forbidden")
    patched = client.patch(f"{API}/projects/{project_id}", json={"description": "tomatoes"}, headers=owner.headers)
    assert patched.json()["description"] == "tomatoes"

    members = client.get(f"{API}/projects/{project_id}/members", headers=viewer.headers).json()["items"]
    assert {m["user_id"]: m["role"] for m in members} == {owner.user_id: "admin", viewer.user_id: "viewer"}
    # The last admin cannot leave or step down.
    _error(client.delete(f"{API}/projects/{project_id}/members/{owner.user_id}", headers=owner.headers), 409)
    _error(client.put(f"{API}/projects/{project_id}/members/{owner.user_id}", json={"role": "member"},
                      headers=owner.headers), 409)
    assert client.delete(f"{API}/projects/{project_id}/members/{viewer.user_id}",
                         headers=owner.headers).status_code == 204
    _error(client.get(f"{API}/projects/{project_id}", headers=viewer.headers), 404)

    listed = client.get(f"{API}/projects", headers=owner.headers).json()
    assert [p["id"] for p in listed["items"]] == [project_id]
    assert client.delete(f"{API}/projects/{project_id}", headers=owner.headers).status_code == 204
    _error(client.get(f"{API}/projects/{project_id}", headers=owner.headers), 404)


def test_duplicate_names_and_codes_are_409(client, accounts):
    owner = accounts.user()
    project_id = _project(client, owner, "dup")
    _error(client.post(f"{API}/projects", json={"name": "dup"}, headers=owner.headers), 409, "conflict")
    assert client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-53"},
                       headers=owner.headers).status_code == 201
    _error(client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-53"}, headers=owner.headers), 409)


def test_plants_pagination_filters_and_updates(client, accounts):
    owner = accounts.user()
    project_id = _project(client, owner)
    made = [client.post(f"{API}/projects/{project_id}/plants", json={"code": f"{r}-{c}", "row": r, "column": c},
                        headers=owner.headers).json()["id"] for r in (1, 2) for c in (1, 2, 3)]
    seen, cursor, pages = [], None, 0
    while True:
        params = {"limit": 4, **({"cursor": cursor} if cursor else {})}
        page = client.get(f"{API}/projects/{project_id}/plants", params=params, headers=owner.headers).json()
        seen += [p["id"] for p in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == made and pages == 2
    row2 = client.get(f"{API}/projects/{project_id}/plants", params={"row": 2}, headers=owner.headers).json()
    assert [p["code"] for p in row2["items"]] == ["2-1", "2-2", "2-3"]
    _error(client.get(f"{API}/projects/{project_id}/plants", params={"cursor": "%%%"}, headers=owner.headers), 400)
    _error(client.get(f"{API}/projects/{project_id}/plants", params={"limit": 0}, headers=owner.headers), 422)

    plant = made[0]
    response = client.patch(f"{API}/projects/{project_id}/plants/{plant}",
                            json={"cultivar": "Micro-Tom", "metadata": {"tray": 4}}, headers=owner.headers)
    assert response.json()["cultivar"] == "Micro-Tom" and response.json()["metadata"] == {"tray": 4}
    _error(client.patch(f"{API}/projects/{project_id}/plants/{plant}", json={"colour": "red"},
                        headers=owner.headers), 422, "invalid_request")
    _error(client.post(f"{API}/projects/{project_id}/plants", json={"code": "big", "metadata": {"x": "y" * 20000}},
                       headers=owner.headers), 422)
    assert client.delete(f"{API}/projects/{project_id}/plants/{plant}", headers=owner.headers).status_code == 204


def test_captures_store_utc_and_filter_by_time(client, accounts):
    owner = accounts.user()
    project_id = _project(client, owner)
    plant = client.post(f"{API}/projects/{project_id}/plants", json={"code": "a"}, headers=owner.headers).json()["id"]
    times = ["2026-05-01T09:00:00+02:00", "2026-05-08T09:00:00Z", "2026-05-15T09:00:00"]
    ids = []
    for when in times:
        response = client.post(f"{API}/projects/{project_id}/captures",
                               json={"plant_id": plant, "captured_at": when, "source": "photos"}, headers=owner.headers)
        assert response.status_code == 201, response.text
        assert response.headers["location"].endswith(f"/captures/{response.json()['id']}")
        ids.append(response.json()["id"])
    first = client.get(f"{API}/projects/{project_id}/captures/{ids[0]}", headers=owner.headers).json()
    assert first["captured_at"] == "2026-05-01T07:00:00Z"
    window = client.get(f"{API}/projects/{project_id}/captures",
                        params={"from": "2026-05-05T00:00:00Z", "to": "2026-05-10T00:00:00Z"},
                        headers=owner.headers).json()["items"]
    assert [c["id"] for c in window] == [ids[1]]
    _error(client.post(f"{API}/projects/{project_id}/captures",
                       json={"plant_id": plant, "captured_at": "yesterday", "source": "photos"},
                       headers=owner.headers), 422)
    _error(client.post(f"{API}/projects/{project_id}/captures",
                       json={"plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "lidar"},
                       headers=owner.headers), 422)
    _error(client.post(f"{API}/projects/{project_id}/captures",
                       json={"plant_id": 999999, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"},
                       headers=owner.headers), 404)


def test_idempotency_key_replays_the_first_answer(client, accounts, sessions):
    from sqlalchemy import func, select

    from phenomvs.store.models import Plant

    owner = accounts.user()
    project_id = _project(client, owner)
    headers = {**owner.headers, "Idempotency-Key": "plant-10-53"}
    first = client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-53"}, headers=headers)
    again = client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-53"}, headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json() and again.headers["idempotent-replayed"] == "true"
    assert again.headers["location"] == first.headers["location"]
    with sessions() as session:
        assert session.scalar(select(func.count()).select_from(Plant)) == 1
    other = client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-54"}, headers=headers)
    assert _error(other, 422, "idempotency_key_reused")["message"].startswith("Idempotency-Key")
    # Keys are per user: another user's same key is a new request.
    member = accounts.user(project_id=project_id, role="member")
    theirs = client.post(f"{API}/projects/{project_id}/plants", json={"code": "10-55"},
                         headers={**member.headers, "Idempotency-Key": "plant-10-53"})
    assert theirs.status_code == 201 and theirs.json()["code"] == "10-55"
    # A project create is idempotent too; a failed create stores nothing to replay.
    key = {**owner.headers, "Idempotency-Key": "p2"}
    _error(client.post(f"{API}/projects", json={"name": "season 1"}, headers=key), 409)
    assert client.post(f"{API}/projects", json={"name": "season 2"}, headers=key).status_code == 201


def test_an_idempotency_key_is_kept_a_day_then_counts_as_new_and_is_swept(client, accounts, sessions, settings):
    from datetime import timedelta

    from sqlalchemy import select, update

    from phenomvs.store.models import IdempotencyRecord, utcnow
    from phenomvs.store.retention import expire_idempotency_records

    owner = accounts.user()
    project_id = _project(client, owner)
    plants = f"{API}/projects/{project_id}/plants"

    def post(code: str, key: str):
        return client.post(plants, json={"code": code}, headers={**owner.headers, "Idempotency-Key": key})

    assert post("1-1", "old").status_code == post("1-2", "fresh").status_code == 201
    _error(post("1-3", "old"), 422, "idempotency_key_reused")  # within the day the key is taken
    day = timedelta(seconds=settings.idempotency_keep_s)
    with sessions() as session, session.begin():
        session.execute(update(IdempotencyRecord).where(IdempotencyRecord.key == "old")
                        .values(created_at=utcnow() - day - timedelta(minutes=1)))
    renewed = post("1-3", "old")  # past the day: a new request, not a reuse
    assert renewed.status_code == 201 and "idempotent-replayed" not in renewed.headers
    assert post("1-3", "old").headers["idempotent-replayed"] == "true"  # and kept again from now on
    with sessions() as session, session.begin():
        session.execute(update(IdempotencyRecord).values(created_at=utcnow() - 2 * day))
        session.execute(update(IdempotencyRecord).where(IdempotencyRecord.key == "fresh")
                        .values(created_at=utcnow() - day / 2))
    assert expire_idempotency_records(sessions, settings.idempotency_keep_s) == 1
    assert expire_idempotency_records(sessions, settings.idempotency_keep_s) == 0
    with sessions() as session:
        assert session.scalars(select(IdempotencyRecord.key)).all() == ["fresh"]


def test_keys_create_list_revoke(client, accounts):
    user = accounts.user()
    made = client.post(f"{API}/keys", json={"name": "laptop"}, headers=user.headers)
    assert made.status_code == 201
    new_key = made.json()["key"]
    assert new_key.startswith("pmv_") and made.json()["prefix"] in new_key
    me = client.get(f"{API}/me", headers={"X-API-Key": new_key}).json()
    assert me["user"]["id"] == user.user_id and me["key"]["name"] == "laptop"
    listed = client.get(f"{API}/keys", headers=user.headers).json()["items"]
    assert len(listed) == 2 and all("key" not in k and "key_hash" not in k for k in listed)
    assert client.delete(f"{API}/keys/{made.json()['id']}", headers=user.headers).status_code == 204
    _error(client.get(f"{API}/me", headers={"Authorization": f"Bearer {new_key}"}), 401, "unauthorized")
    # Another user's key id is not found, not revocable.
    other = accounts.user()
    other_id = client.get(f"{API}/me", headers=other.headers).json()["key"]["id"]
    _error(client.delete(f"{API}/keys/{other_id}", headers=user.headers), 404)


def test_superuser_makes_users_and_keys(client, accounts):
    admin = accounts.admin
    response = client.post(f"{API}/users", json={"name": "ana", "email": "ana@lab.org"}, headers=admin.headers)
    assert response.status_code == 201, response.text
    user_id = response.json()["id"]
    _error(client.post(f"{API}/users", json={"name": "ana"}, headers=admin.headers), 409)
    key = client.post(f"{API}/users/{user_id}/keys", json={"name": "ana"}, headers=admin.headers).json()["key"]
    assert client.get(f"{API}/me", headers={"Authorization": f"Bearer {key}"}).json()["user"]["name"] == "ana"
    _error(client.post(f"{API}/users", json={"name": "bob"}, headers={"Authorization": f"Bearer {key}"}), 403)
    _error(client.get(f"{API}/users", headers={"Authorization": f"Bearer {key}"}), 403)
    names = [u["name"] for u in client.get(f"{API}/users", headers=admin.headers).json()["items"]]
    assert names == ["admin", "ana"]


def test_superuser_lists_and_revokes_any_users_keys(client, accounts):
    admin, user = accounts.admin, accounts.user()
    second = client.post(f"{API}/keys", json={"name": "laptop"}, headers=user.headers).json()
    listed = client.get(f"{API}/users/{user.user_id}/keys", headers=admin.headers)
    assert listed.status_code == 200, listed.text
    keys = listed.json()["items"]
    assert [k["name"] for k in keys] == ["default", "laptop"] and all("key" not in k for k in keys)
    # The pair must match: the key of another user under this user's id revokes nothing.
    admins_key = client.get(f"{API}/me", headers=admin.headers).json()["key"]["id"]
    _error(client.delete(f"{API}/users/{user.user_id}/keys/{admins_key}", headers=admin.headers), 404)
    _error(client.get(f"{API}/users/999999/keys", headers=admin.headers), 404)
    assert client.delete(f"{API}/users/{user.user_id}/keys/{second['id']}", headers=admin.headers).status_code == 204
    _error(client.get(f"{API}/me", headers={"Authorization": f"Bearer {second['key']}"}), 401, "unauthorized")
    assert client.get(f"{API}/me", headers=user.headers).status_code == 200  # the user's other key still works
    keys = {k["name"]: k for k in client.get(f"{API}/users/{user.user_id}/keys", headers=admin.headers).json()["items"]}
    assert keys["laptop"]["revoked_at"] is not None and keys["default"]["revoked_at"] is None
    # A plain user can do neither, not even on their own id.
    _error(client.get(f"{API}/users/{user.user_id}/keys", headers=user.headers), 403)
    _error(client.delete(f"{API}/users/{user.user_id}/keys/{keys['default']['id']}", headers=user.headers), 403)


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer nope"}, {"Authorization": "Basic abc"},
                                     {"X-API-Key": "pmv_000000000000_" + "a" * 43}])
def test_bad_or_missing_keys_are_401(client, headers):
    error = _error(client.get(f"{API}/projects", headers=headers), 401, "unauthorized")
    assert "key" in error["message"].lower() or "bearer" in error["message"].lower()


def test_malformed_bodies_are_4xx_with_the_error_body(client, accounts):
    user = accounts.user()
    _error(client.post(f"{API}/projects", content=b"{not json", headers={**user.headers,
                                                                         "Content-Type": "application/json"}), 400)
    _error(client.post(f"{API}/projects", json={"name": ""}, headers=user.headers), 422)
    _error(client.post(f"{API}/projects", json=[1, 2], headers=user.headers), 422)
    _error(client.get(f"{API}/projects/abc", headers=user.headers), 422)
    _error(client.get(f"{API}/nothing-here", headers=user.headers), 404)
    _error(client.put(f"{API}/projects", headers=user.headers), 405)


def test_options_publish_the_schema(client, accounts):
    user = accounts.user()
    body = client.get(f"{API}/options", headers=user.headers).json()
    assert body["stages"] == ["reconstruct", "traits", "fruit"]
    assert "reconstruct" in body["schema"]["properties"] and "traits" in body["schema"]["properties"]


def test_metrics_count_jobs_by_state(client, accounts):
    _error(client.get("/metrics"), 401, "unauthorized")  # a key, as for every route but the health checks
    response = client.get("/metrics", headers=accounts.user().headers)
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/plain")
    text = response.text
    for state in ("queued", "running", "succeeded", "failed", "canceled"):
        assert f'phenomvs_jobs{{state="{state}"}}' in text
    assert "phenomvs_broker_up" in text


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_metrics_can_be_opened_to_a_scraper_without_a_key(settings, monkeypatch):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from phenomvs.store.settings import ServiceSettings
    from phenomvs_api.app import create_app

    monkeypatch.setenv("PHENOMVS_METRICS_PUBLIC", "1")
    assert ServiceSettings.from_env().metrics_public is True
    with TestClient(create_app(replace(settings, metrics_public=True))) as client:
        response = client.get("/metrics")
        assert response.status_code == 200 and 'phenomvs_jobs{state="queued"}' in response.text
        _error(client.get(f"{API}/projects"), 401)  # it opens /metrics only


def test_openapi_documents_every_route(client):
    spec = client.get(f"{API}/openapi.json").json()
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            where = f"{method.upper()} {path}"
            assert operation.get("summary"), f"{where} has no summary"
            if path.startswith(API) and path not in (f"{API}/healthz", f"{API}/readyz"):
                assert "401" in operation["responses"], f"{where} does not document 401"
                assert operation["responses"]["401"]["content"]["application/json"]["schema"]["$ref"].endswith(
                    "/ErrorBody"), where
    assert client.get(f"{API}/docs").status_code == 200


def test_every_route_is_reached_by_its_own_path(app):
    """No route shadows another: the routers are included hot ones first (app.py), and a request goes to the first
    route whose path matches, so each documented operation, its path parameters filled in as numbers and as
    words, must land on a route of that path (the route FastAPI selected is ``scope["route"]``; no key is sent,
    the 401 comes after the selection)."""
    import re

    from fastapi.testclient import TestClient

    selected = []

    async def recording(scope, receive, send):  # noqa: ANN001 - ASGI
        await app(scope, receive, send)
        if scope["type"] == "http":
            selected.append(scope.get("route"))

    with TestClient(recording, raise_server_exceptions=False) as client:
        spec = client.get(f"{API}/openapi.json").json()
        for path, operations in spec["paths"].items():
            for method, operation in operations.items():
                for filler in ("7", "word"):
                    client.request(method.upper(), re.sub(r"\{[^}]+\}", filler, path))
                    route = selected[-1]
                    if filler == "word" and route is None:  # an integer parameter: no route takes a word
                        continue
                    assert route is not None, (method, path, filler)
                    # the route's own path (after its routers' prefixes), not another that also matches
                    assert path.endswith(route.path), (method, path, filler, route.path)
    assert len(selected) > 150


def test_oversized_and_deeply_nested_json_are_4xx(client, accounts):
    user = accounts.user()
    big = {"name": "x", "description": "y" * (2 << 20)}
    response = client.post(f"{API}/projects", json=big, headers=user.headers)
    _error(response, 413, "too_large")
    nested = "[" * 100_000 + "]" * 100_000
    response = client.post(f"{API}/projects", content=nested.encode(),
                           headers={**user.headers, "Content-Type": "application/json"})
    assert response.status_code in (400, 422), response.text
    assert client.get("/healthz").status_code == 200  # and the service keeps serving


def test_a_served_app_freezes_its_start_up_objects_and_a_test_app_does_not(app, monkeypatch):
    # `phenomvs serve` sets PHENOMVS_SERVED=1 for its API processes: their collections then skip the
    # start-up objects (the load test's p99 came from 50-225 ms collections walking them). An app built in a
    # test process must not freeze it: frozen cycles are never freed.
    import gc

    from fastapi.testclient import TestClient

    from phenomvs_api.app import SERVED_ENV

    gc.unfreeze()
    monkeypatch.delenv(SERVED_ENV, raising=False)
    with TestClient(app) as plain:
        assert plain.get("/healthz").status_code == 200
        assert gc.get_freeze_count() == 0
    monkeypatch.setenv(SERVED_ENV, "1")
    try:
        with TestClient(app) as served:
            assert served.get("/healthz").status_code == 200
            assert gc.get_freeze_count() > 10_000  # the libraries' modules, classes and functions at least
    finally:
        gc.unfreeze()


def test_a_served_app_prepares_every_route_before_its_first_request(settings, monkeypatch):
    # FastAPI prepares a route's handling (pydantic adapters of its parameters and response) the first time a
    # request is compared with it: under load each API process's first poll and first upload paid for the
    # routes before them (75-190 ms), and the polls beside them waited. A served app prepares all at start-up.
    import gc

    import pydantic
    from fastapi.testclient import TestClient

    from phenomvs_api.app import SERVED_ENV, create_app

    built = []
    adapter_init = pydantic.TypeAdapter.__init__

    def counted(self, *args, **kwargs):
        built.append(args[0] if args else kwargs.get("type"))
        adapter_init(self, *args, **kwargs)

    monkeypatch.setattr(pydantic.TypeAdapter, "__init__", counted)

    def first_requests_build(served: bool) -> int:
        if served:
            monkeypatch.setenv(SERVED_ENV, "1")
        else:
            monkeypatch.delenv(SERVED_ENV, raising=False)
        try:
            with TestClient(create_app(settings)) as client:
                built.clear()
                assert client.get(f"{API}/projects/1/jobs/1").status_code == 401  # routed, then refused
                assert client.get(f"{API}/projects/1/captures/1/artifacts").status_code == 401
                assert client.get("/brapi/v2/serverinfo").status_code in (200, 401)
                assert client.get(f"{API}/no-such-route").status_code == 404  # compared with every route
                return len(built)
        finally:
            gc.unfreeze()  # a served app froze its start-up objects

    assert first_requests_build(served=False) > 50  # the control: left to the first requests, they build
    assert first_requests_build(served=True) == 0
