"""Property-based fuzzing of the whole OpenAPI schema with schemathesis 4.x, against the real app on the real
Postgres: for every operation, requests drawn from its schema (half with random path ids, half aimed at real
objects so the handlers run past the 404), and every answer must be no 5xx, a documented status, the declared
content type and a body that matches the declared schema. Bounded in time: ``PHENOMVS_FUZZ_SECONDS`` (default
75) split evenly over the operations, and a cap of examples per operation.
"""

from __future__ import annotations

import os
import time

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from sqlalchemy import text

from phenomvs.store.db import make_engine
from reliability.conftest import admin_key, small_settings
from reliability.corpus import jpeg, ply_ascii

API = "/api/v1"
BUDGET_S = float(os.environ.get("PHENOMVS_FUZZ_SECONDS", "75"))
MAX_EXAMPLES = int(os.environ.get("PHENOMVS_FUZZ_EXAMPLES", "12"))


def _far_ids(url: str) -> None:
    """Start every id sequence at 10^6: random small ids the fuzzer draws (0, 1, 2 ...) hit nothing, so it cannot
    revoke its own key by chance; the real objects are reached through the pinned path parameters instead."""
    engine = make_engine(url)
    with engine.begin() as connection:
        for (name,) in connection.execute(text("SELECT sequence_name FROM information_schema.sequences")):
            connection.execute(text(f'ALTER SEQUENCE "{name}" RESTART WITH 1000000'))
    engine.dispose()


class World:
    """Real objects for the pinned path parameters, made again whenever a fuzzed DELETE removed them."""

    def __init__(self, client: TestClient, headers: dict[str, str]) -> None:
        self.client, self.headers, self.ids = client, headers, {}

    def ensure(self) -> dict[str, int]:
        c, h, ids = self.client, self.headers, self.ids
        if ids and all(c.get(f"{API}/projects/{ids['project_id']}/{kind}/{ids[key]}", headers=h).status_code == 200
                       for kind, key in (("plants", "plant_id"), ("captures", "capture_id"), ("jobs", "job_id"))):
            return ids
        project = c.post(f"{API}/projects", json={"name": f"fuzz-{time.monotonic_ns()}"}, headers=h).json()["id"]
        plant = c.post(f"{API}/projects/{project}/plants", json={"code": "1-1"}, headers=h).json()["id"]
        capture = c.post(f"{API}/projects/{project}/captures", headers=h, json={
            "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
        added = c.post(f"{API}/projects/{project}/captures/{capture}/cloud", headers=h,
                       files=[("file", ("p.ply", ply_ascii([(0, 0, 0), (0.1, 0, 0.2), (0, 0.1, 0.4)])))]).json()
        job = c.post(f"{API}/projects/{project}/jobs", headers=h, json={"capture_id": capture}).json()
        user = c.post(f"{API}/users", json={"name": f"fuzz-user-{time.monotonic_ns()}"}, headers=h).json()
        upload = c.post(f"{API}/projects/{project}/environment/readings", headers={**h, "Content-Type": "text/csv"},
                        content=b"sensor,timestamp,x,y,variable,value,unit\ns1,2026-05-01T09:00:00Z,1,1,"
                                b"temperature,21,\xc2\xb0C\n").json()
        ids.update(project_id=project, plant_id=plant, capture_id=capture, artifact_id=added["added"][0]["id"],
                   job_id=job.get("id", 0), user_id=user.get("id", 0), upload_id=upload.get("id", 0))
        return ids


@pytest.fixture(scope="module")
def fuzz_app(pg_url, tmp_path_factory):
    from phenomvs_api.app import create_app

    _far_ids(pg_url)
    key = admin_key(pg_url)
    app = create_app(small_settings(tmp_path_factory.mktemp("fuzz"), pg_url))
    with TestClient(app, raise_server_exceptions=False) as client:
        world = World(client, key.headers)
        world.ensure()
        client.post(f"{API}/projects/{world.ids['project_id']}/captures", headers=key.headers, json={
            "plant_id": world.ids["plant_id"], "captured_at": "2026-05-02T09:00:00Z", "source": "photos"})
        yield app, key, world


def _checks():
    from schemathesis.checks import (
        content_type_conformance,
        not_a_server_error,
        response_schema_conformance,
        status_code_conformance,
    )

    return [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


def test_fuzz_the_whole_openapi_schema(fuzz_app):
    import schemathesis

    app, key, world = fuzz_app
    schema = schemathesis.openapi.from_asgi(f"{API}/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 50, "the schema lost its operations"
    per_operation_s = BUDGET_S / len(operations)
    checks = _checks()
    failures: list[str] = []
    calls = 0
    started = time.monotonic()
    for operation in operations:
        ids = world.ensure()
        names = {p.name for p in operation.path_parameters}
        pinned = {name: ids[name] for name in names if name in ids}
        strategy = operation.as_strategy()
        if pinned:
            strategy = st.one_of(strategy, operation.as_strategy(path_parameters=pinned))
        deadline = time.monotonic() + per_operation_s

        @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None, derandomize=True,
                  phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
        @given(case=strategy)
        def run(case):
            nonlocal calls
            if time.monotonic() > deadline:
                return
            calls += 1
            response = case.call(headers=key.headers)
            try:
                case.validate_response(response, checks=checks)
            except (Exception, BaseExceptionGroup) as exc:  # noqa: BLE001 - schemathesis raises a FailureGroup
                failures.append(f"{case.method} {case.formatted_path} -> {response.status_code}: "
                                f"{' '.join(str(exc).split())[:400]}")

        run()
    elapsed = time.monotonic() - started
    print(f"fuzz: {len(operations)} operations, {calls} requests, {elapsed:.1f} s, {len(failures)} failures")
    assert calls >= len(operations), "the fuzzer hardly ran"
    assert not failures, "\n".join(sorted(set(failures))[:30])
    # The service is still whole afterwards.
    assert world.client.get("/readyz").status_code == 200
    assert world.client.post(f"{API}/projects/{world.ensure()['project_id']}/captures", headers=key.headers, json={
        "plant_id": world.ids["plant_id"], "captured_at": "2026-05-03T09:00:00Z", "source": "photos"}).status_code == 201
    assert jpeg()  # the corpus helpers import cleanly in this module too
