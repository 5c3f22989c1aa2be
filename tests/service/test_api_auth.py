"""The authorization matrix: every route (read from the app's OpenAPI description, so a new route without
a rule here fails) against no key, a revoked key, each project role, and a member of another project.

Rules: ``public`` needs no key; ``user`` any valid key; ``superuser``; ``viewer`` / ``member`` / ``admin``
the least role in the route's project. Another project's objects answer 404, as if they did not exist.
"""

from __future__ import annotations

import hashlib
import json

import pytest
from corpus import jpeg, ply_ascii

from phenomvs.store.db import transaction
from phenomvs.store.models import ApiKey, Artifact, Job
from phenomvs.store.storage import LocalStorage

API = "/api/v1"
P = f"{API}/projects/{{project_id}}"
RULES = {
    ("GET", "/healthz"): "public", ("GET", "/readyz"): "public", ("GET", "/metrics"): "user",
    ("GET", f"{API}/healthz"): "public", ("GET", f"{API}/readyz"): "public",
    ("GET", f"{API}/me"): "user", ("GET", f"{API}/keys"): "user", ("POST", f"{API}/keys"): "user",
    ("DELETE", f"{API}/keys/{{key_id}}"): "user", ("GET", f"{API}/options"): "user",
    ("POST", f"{API}/projects"): "user", ("GET", f"{API}/projects"): "user",
    ("GET", f"{API}/users"): "superuser", ("POST", f"{API}/users"): "superuser",
    ("POST", f"{API}/users/{{user_id}}/keys"): "superuser", ("GET", f"{API}/users/{{user_id}}/keys"): "superuser",
    ("DELETE", f"{API}/users/{{user_id}}/keys/{{key_id}}"): "superuser",
    ("GET", P): "viewer", ("PATCH", P): "admin", ("DELETE", P): "admin",
    ("GET", f"{P}/storage"): "viewer", ("PUT", f"{P}/quota"): "superuser",
    ("GET", f"{P}/members"): "viewer", ("PUT", f"{P}/members/{{user_id}}"): "admin",
    ("DELETE", f"{P}/members/{{user_id}}"): "admin",
    ("POST", f"{P}/plants"): "member", ("GET", f"{P}/plants"): "viewer", ("GET", f"{P}/plants/{{plant_id}}"): "viewer",
    ("PATCH", f"{P}/plants/{{plant_id}}"): "member", ("DELETE", f"{P}/plants/{{plant_id}}"): "member",
    ("POST", f"{P}/captures"): "member", ("GET", f"{P}/captures"): "viewer",
    ("GET", f"{P}/captures/{{capture_id}}"): "viewer", ("DELETE", f"{P}/captures/{{capture_id}}"): "member",
    ("GET", f"{P}/captures/{{capture_id}}/artifacts"): "viewer",
    ("POST", f"{P}/captures/{{capture_id}}/photos"): "member", ("POST", f"{P}/captures/{{capture_id}}/cloud"): "member",
    ("POST", f"{P}/jobs"): "member", ("GET", f"{P}/jobs"): "viewer", ("GET", f"{P}/jobs/{{job_id}}"): "viewer",
    ("POST", f"{P}/jobs/{{job_id}}/cancel"): "member", ("POST", f"{P}/jobs/{{job_id}}/restart"): "member",
    ("POST", f"{P}/jobs/{{job_id}}/rerun"): "member", ("GET", f"{P}/jobs/{{job_id}}/artifacts"): "viewer",
    ("GET", f"{P}/artifacts/{{artifact_id}}"): "viewer", ("GET", f"{P}/artifacts/{{artifact_id}}/content"): "viewer",
    ("HEAD", f"{P}/artifacts/{{artifact_id}}/content"): "viewer", ("GET", f"{P}/jobs/{{job_id}}/traits"): "viewer",
    ("GET", f"{P}/plants/{{plant_id}}/series"): "viewer", ("GET", f"{P}/series"): "viewer",
    # growth and climate
    ("PUT", f"{P}/layout"): "member", ("GET", f"{P}/layout"): "viewer",
    ("POST", f"{P}/environment/readings"): "member", ("GET", f"{P}/environment/readings"): "viewer",
    ("GET", f"{P}/environment/uploads"): "viewer", ("GET", f"{P}/environment/uploads/{{upload_id}}"): "viewer",
    ("DELETE", f"{P}/environment/uploads/{{upload_id}}"): "member",
    ("GET", f"{P}/environment/map"): "viewer", ("GET", f"{P}/environment/selection"): "viewer",
    ("GET", f"{P}/growth/plants/{{plant_id}}"): "viewer", ("GET", f"{P}/growth/compare"): "viewer",
    ("POST", f"{P}/yields"): "member", ("GET", f"{P}/yields"): "viewer",
    ("DELETE", f"{P}/yields/uploads/{{upload_id}}"): "member",
    ("POST", f"{P}/validation/manual"): "member", ("GET", f"{P}/validation/manual/report"): "viewer",
    ("DELETE", f"{P}/validation/manual/uploads/{{upload_id}}"): "member",
    ("POST", f"{P}/captures/{{capture_id}}/reference"): "member",
    ("GET", f"{P}/captures/{{capture_id}}/reference/report"): "viewer",
    # resumable chunked uploads
    ("POST", f"{P}/captures/{{capture_id}}/uploads"): "member", ("GET", f"{P}/uploads/{{chunked_id}}"): "viewer",
    ("PUT", f"{P}/uploads/{{chunked_id}}/files/{{file_index}}/parts/{{part_number}}"): "member",
    ("POST", f"{P}/uploads/{{chunked_id}}/commit"): "member", ("DELETE", f"{P}/uploads/{{chunked_id}}"): "member",
    # live progress (server-sent events; the matrix reads them with ?timeout=0.1 so they end)
    ("GET", f"{P}/events"): "viewer", ("GET", f"{P}/jobs/{{job_id}}/events"): "viewer",
    # webhooks (admins: they hold the secrets)
    ("POST", f"{P}/webhooks"): "admin", ("GET", f"{P}/webhooks"): "admin",
    ("GET", f"{P}/webhooks/{{webhook_id}}"): "admin", ("DELETE", f"{P}/webhooks/{{webhook_id}}"): "admin",
    ("GET", f"{P}/webhooks/{{webhook_id}}/deliveries"): "admin",
    # BrAPI v2: any valid key; the answers hold only the caller's projects (tested in test_brapi.py)
    **{("GET", f"/brapi/v2/{call}"): "user" for call in ("serverinfo", "observationunits", "variables",
                                                          "observations", "observations/table")},
}
RANK = {"viewer": 1, "member": 2, "admin": 3}
OBJECT_PARAMS = ("plant_id", "capture_id", "job_id", "artifact_id", "upload_id", "chunked_id", "webhook_id")
LAYOUT = {"rows": 2, "columns": 2, "row_spacing": 1, "plant_spacing": 0.5}
READINGS = b"timestamp,sensor,row,column,temperature[\xc2\xb0C]\n2026-05-01T12:00:00Z,s1,1,1,24.5\n"


def _routes(client) -> set[tuple[str, str]]:
    spec = client.get(f"{API}/openapi.json").json()
    return {(method.upper(), path) for path, operations in spec["paths"].items() for method in operations}


def test_every_route_has_a_rule(client):
    routes = _routes(client)
    assert routes - set(RULES) == set(), "routes without an authorization rule: add them to RULES"
    assert set(RULES) - routes == set(), "rules for routes that do not exist"


def _world(client, accounts, sessions, settings, name: str) -> dict:
    """A project with one of everything, made by its admin through the API."""
    admin = accounts.user()
    h = admin.headers
    project = client.post(f"{API}/projects", json={"name": name, "layout": LAYOUT}, headers=h).json()["id"]
    plant = client.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]

    def capture(source):
        return client.post(f"{API}/projects/{project}/captures", headers=h, json={
            "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": source}).json()["id"]

    photos, cloud = capture("photos"), capture("cloud")
    upload = client.post(f"{API}/projects/{project}/captures/{photos}/photos", headers=h,
                         files=[("files", ("upper/a.jpg", jpeg()))]).json()["added"][0]["id"]
    client.post(f"{API}/projects/{project}/captures/{cloud}/cloud", headers=h,
                files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0, 0, 1), (1, 0, 0)])))])
    job = client.post(f"{API}/projects/{project}/jobs", json={"capture_id": cloud}, headers=h)
    assert job.status_code == 202, job.text
    job = job.json()["id"]
    storage = LocalStorage(settings.storage_dir)
    with transaction(sessions) as session:
        key = f"projects/{project}/jobs/{job}/traits/traits.json"
        stored = storage.put_stream(key, [json.dumps({"schema": "phenomvs.traits/1"}).encode()])
        session.add(Artifact(project_id=project, capture_id=cloud, job_id=job, stage="traits", kind="result",
                             name="traits.json", path=key, media_type="application/json", size=stored.size,
                             sha256=stored.sha256))
    readings = client.post(f"{API}/projects/{project}/environment/readings", content=READINGS, headers={
        **h, "Content-Type": "text/csv"})
    assert readings.status_code == 201, readings.text
    data = jpeg()
    chunked = client.post(f"{API}/projects/{project}/captures/{photos}/uploads", headers=h, json={
        "files": [{"name": "b.jpg", "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}]})
    assert chunked.status_code == 201, chunked.text
    webhook = client.post(f"{API}/projects/{project}/webhooks", headers=h, json={"url": "http://127.0.0.1:9/x"})
    assert webhook.status_code == 201, webhook.text
    roles = {"admin": admin}
    for role in ("viewer", "member"):
        roles[role] = accounts.user(project_id=project, role=role)
    return {"project_id": project, "plant_id": plant, "capture_id": photos, "cloud_id": cloud, "job_id": job,
            "artifact_id": upload, "upload_id": readings.json()["id"], "chunked_id": chunked.json()["id"],
            "webhook_id": webhook.json()["id"],            "user_id": roles["viewer"].user_id,
            "roles": roles}


def _url(path: str, world: dict, other: dict | None = None) -> str:
    """The route's URL with ``world``'s ids; object ids from ``other`` where given (a foreign object)."""
    ids = {k: world[k] for k in ("project_id", "plant_id", "job_id", "artifact_id", "upload_id", "chunked_id",
                                 "webhook_id", "user_id")}
    ids["capture_id"] = world["cloud_id"] if path.endswith("/cloud") else world["capture_id"]
    if other is not None:
        for name in OBJECT_PARAMS:
            ids[name] = other["cloud_id"] if name == "capture_id" and path.endswith("/cloud") else other[name]
    ids["key_id"], ids["file_index"], ids["part_number"] = 1, 0, 1
    return path.format(**ids)


#: Valid bodies, for the calls that must get past validation to reach the object look-up.
VALID = {("PATCH", f"{P}/plants/{{plant_id}}"): {"cultivar": "Ailsa Craig"},
         ("POST", f"{P}/jobs/{{job_id}}/rerun"): {"from_stage": "traits"},
         ("POST", f"{P}/captures/{{capture_id}}/uploads"): {"files": [{"name": "c.jpg", "size": 10,
                                                                      "sha256": "0" * 64}]}}


def _call(client, method: str, url: str, headers: dict, body: dict | None = None):
    # Bodies that are invalid on purpose: a route that lets the caller through answers 422, changing nothing.
    if url.endswith("/events"):
        url += "?timeout=0.1"
    if body is not None:
        return client.request(method, url, json=body, headers=headers)
    if method in ("POST", "PUT", "PATCH"):
        if url.endswith(("/photos", "/cloud")):
            return client.request(method, url, content=b"--b--\r\n",
                                  headers={**headers, "Content-Type": "multipart/form-data; boundary=b"})
        if url.endswith(("/cancel", "/restart")):
            return client.request(method, url, headers=headers)
        return client.request(method, url, json={"not a field": True}, headers=headers)
    return client.request(method, url, headers=headers)


@pytest.fixture
def worlds(client, accounts, sessions, settings):
    a = _world(client, accounts, sessions, settings, "A")
    b = _world(client, accounts, sessions, settings, "B")
    revoked = accounts.user(project_id=a["project_id"], role="admin")
    with transaction(sessions) as session:
        for key in session.query(ApiKey).filter(ApiKey.user_id == revoked.user_id):
            key.revoked_at = key.created_at
    return a, b, revoked


def test_authorization_matrix(client, accounts, worlds, sessions):
    a, b, revoked = worlds
    outsider = b["roles"]["admin"]  # admin of B, nothing in A
    failures = []

    def expect(what, response, statuses):
        if response.status_code not in statuses:
            failures.append(f"{what}: {response.status_code} (expected {sorted(statuses)}) {response.text[:150]}")

    for (method, path), rule in sorted(RULES.items()):
        url = _url(path, a)
        where = f"{method} {path}"
        if rule == "public":
            expect(f"{where} without a key", client.request(method, url), {200})
            continue
        expect(f"{where} without a key", _call(client, method, url, {}), {401})
        expect(f"{where} with a revoked key", _call(client, method, url, revoked.headers), {401})
        if rule == "user":
            continue
        if rule == "superuser":
            expect(f"{where} as a plain user", _call(client, method, url, a["roles"]["admin"].headers), {403})
            continue
        # Project routes.
        expect(f"{where} by a member of another project", _call(client, method, url, outsider.headers), {404})
        if any(f"{{{name}}}" in path for name in OBJECT_PARAMS):
            foreign = _url(path, a, other=b)
            expect(f"{where} with another project's object",
                   _call(client, method, foreign, a["roles"]["admin"].headers, VALID.get((method, path))), {404})
        for role, account in a["roles"].items():
            if RANK[role] < RANK[rule]:
                expect(f"{where} as {role}", _call(client, method, url, account.headers), {403})
            elif method != "DELETE":  # deletes at an allowed role are tested in their own tests
                expect(f"{where} as {role}", _call(client, method, url, account.headers), {200, 202, 206, 409, 422})
    # Ids in a body are scoped too: A's admin cannot use B's plant or capture in A.
    admin = a["roles"]["admin"].headers
    expect("a capture of another project's plant", client.post(f"{API}/projects/{a['project_id']}/captures", json={
        "plant_id": b["plant_id"], "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}, headers=admin), {404})
    expect("a job on another project's capture", client.post(f"{API}/projects/{a['project_id']}/jobs",
                                                             json={"capture_id": b["cloud_id"]}, headers=admin), {404})
    expect("series of another project's plant", client.get(f"{API}/projects/{a['project_id']}/plants/"
                                                           f"{b['plant_id']}/series", headers=admin), {404})
    assert not failures, "\n".join(failures)
    # Nothing of A changed hands: its job is still A's.
    with sessions() as session:
        assert session.get(Job, a["job_id"]).project_id == a["project_id"]
