"""The key and project-role check that every project route starts with: one query, the same answers as the
two-step check (authenticate the key, then look the role up), and a job-status poll of three ORM queries (none
on PostgreSQL, where it has prepared SQL of its own)."""

from __future__ import annotations

from contextlib import contextmanager
from datetime import datetime, timezone

import pytest
from sqlalchemy import event

from phenomvs.store import auth
from phenomvs.store.access import Forbidden, NotFound, key_project_access, project_access
from phenomvs.store.db import transaction
from phenomvs.store.models import ApiKey, Capture, CaptureSource, Job, Plant, Project, Role

API = "/api/v1"


@contextmanager
def counted_statements(engine):
    statements: list[str] = []

    def count(conn, cursor, statement, parameters, context, executemany):  # noqa: ANN001, PLR0913 - event API
        statements.append(statement)

    event.listen(engine, "before_cursor_execute", count)
    try:
        yield statements
    finally:
        event.remove(engine, "before_cursor_execute", count)


def two_step(session, key: str, project_id: int, needed: Role):
    """What the routes did before: the key, then the role (the reference the one query must agree with)."""
    row = auth.authenticate(session, key)
    if row is None:
        return None
    return row, project_access(session, row.user, project_id, needed)


def outcome(check, session, key: str, project_id: int, needed: Role):
    try:
        found = check(session, key, project_id, needed)
    except (NotFound, Forbidden) as exc:
        return type(exc).__name__
    if found is None:
        return None
    row, access = found
    return row.id, access.project.id, access.user.id, access.role


@pytest.fixture
def world(sessions, accounts):
    with transaction(sessions) as session:
        mine, other = Project(name="mine", layout={"rows": 2}), Project(name="other")
        session.add_all([mine, other])
        session.flush()
        ids = mine.id, other.id
    viewer = accounts.user(project_id=ids[0], role="viewer")
    member = accounts.user(project_id=ids[0], role="member")
    outsider = accounts.user(project_id=ids[1], role="admin")
    revoked = accounts.user(project_id=ids[0], role="admin")
    with transaction(sessions) as session:
        auth.revoke(session, session.get(ApiKey, auth.authenticate(session, revoked.key).id))
    return {"mine": ids[0], "other": ids[1], "viewer": viewer.key, "member": member.key,
            "outsider": outsider.key, "revoked": revoked.key, "admin": accounts.admin.key}


def keys_and_needs(world):
    wrong_secret = world["viewer"][:-4] + ("AAAA" if not world["viewer"].endswith("AAAA") else "BBBB")
    keys = [world[k] for k in ("viewer", "member", "outsider", "revoked", "admin")] + [wrong_secret, "pmv_nonsense"]
    projects = [world["mine"], world["other"], 999_999]
    return [(k, p, n) for k in keys for p in projects for n in (Role.viewer, Role.member, Role.admin)]


def test_one_query_agrees_with_the_two_step_check_on_every_key_project_and_role(world, sessions):
    cases = keys_and_needs(world)
    seen = set()
    for key, project_id, needed in cases:
        with sessions() as session:
            expected = outcome(two_step, session, key, project_id, needed)
        with sessions() as session:
            assert outcome(key_project_access, session, key, project_id, needed) == expected, (key, project_id, needed)
        seen.add(expected if not isinstance(expected, tuple) else "granted")
    assert seen == {None, "NotFound", "Forbidden", "granted"}  # every outcome came up


def test_the_check_is_one_query_and_the_layout_is_read_only_when_asked_for(world, sessions, _engines, db_url):
    with transaction(sessions) as session:  # last_used_at is written at most once a minute: now, not below
        key_project_access(session, world["member"], world["mine"], Role.member)
    with sessions() as session, counted_statements(_engines[db_url]) as statements:
        _, access = key_project_access(session, world["member"], world["mine"], Role.member)
        assert len(statements) == 1
        assert "layout" not in statements[0]  # up to 100,000 positions: not loaded for every request
        assert access.project.layout == {"rows": 2}  # loaded when a route reads it
        assert len(statements) == 2


def test_a_status_poll_costs_three_queries_and_answers_the_job(client, accounts, sessions):
    with transaction(sessions) as session:
        project = Project(name="polled")
        session.add(project)
        session.flush()
        plant = Plant(project_id=project.id, code="1-1")
        session.add(plant)
        session.flush()
        capture = Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.cloud,
                          captured_at=datetime.now(timezone.utc))
        session.add(capture)
        session.flush()
        job = Job(project_id=project.id, capture_id=capture.id, stages=["traits"], options={},
                  log=[{"message": f"line {i}"} for i in range(60)])
        session.add(job)
        session.flush()
        ids = project.id, job.id
    viewer = accounts.user(project_id=ids[0], role="viewer")
    path = f"{API}/projects/{ids[0]}/jobs/{ids[1]}"
    client.get(path, headers=viewer.headers)  # last_used_at written once a minute: not in the counted poll
    with counted_statements(client.app.state.engine) as statements:
        answer = client.get(path, headers=viewer.headers)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert (body["id"], body["state"], body["queue_position"], len(body["log"])) == (ids[1], "queued", 0, 50)
    assert body["log"][-1] == {"message": "line 59"} and body["created_at"].endswith("Z")
    if client.app.state.fast_reads is None:
        # the key and role, the job, the queue position; a transaction's BEGIN is not a statement here
        assert len(statements) == 3, statements
    else:  # PostgreSQL: prepared SQL of its own, outside the ORM (test_fastread.py); the app's background
        # sweeps share the engine, so only the ORM's key reads are counted
        assert [s for s in statements if "api_keys" in s] == [], statements
    assert client.get(f"{path}?log=0", headers=viewer.headers).json()["log"] == []
    missing = client.get(f"{API}/projects/{ids[0]}/jobs/{ids[1] + 1}", headers=viewer.headers)
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"
    assert client.get(path, headers={"Authorization": "Bearer pmv_nonsense"}).status_code == 401
