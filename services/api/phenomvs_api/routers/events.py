"""Live progress as server-sent events (``text/event-stream``), per job and per project.

The stream polls the database (every ``EVENT_POLL_S`` seconds, a short indexed query) and sends what
changed since the last look, so it works whichever process (API, worker on another machine) wrote the
change, and needs no broker of its own. Events (``event:`` field; ``data:`` a JSON object with
``job_id``, ``project_id``, ``state``, ``stage``, ``progress`` (overall percent), ``stage_progress``,
``error`` and ``time``):

- ``job.created``: a job appeared (project stream); ``job.state``: the state when a job stream opens;
- ``stage.started``: the job's current stage changed while it runs;
- ``job.progress``: the overall percent moved (by 1 or more);
- ``job.succeeded``, ``job.failed``, ``job.canceled``: it ended. A job stream closes after this event.

Changes faster than the poll are coalesced (a stage that starts and ends between two looks gives its end
only; percent steps are not all seen), but a job's creation and its end are never missed.

Comments (``: keep-alive``) are sent every ``KEEPALIVE_S`` seconds so proxies keep the connection.
``?timeout=`` (seconds, default 1 hour) ends a stream; clients reconnect, as EventSource does on its own.
"""

from __future__ import annotations

import asyncio
import json
import time
from datetime import datetime, timedelta, timezone
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from sqlalchemy import or_, select

from phenomvs.store.access import get_in_project
from phenomvs.store.models import Job, JobState, Role
from phenomvs.store.times import iso_utc
from phenomvs_api.deps import caller_access
from phenomvs_api.errors import responses

router = APIRouter(prefix="/projects/{project_id}", tags=["events"], responses=responses(401, 404))
EVENT_POLL_S = 0.5
KEEPALIVE_S = 15.0
Timeout = Annotated[float, Query(gt=0, le=24 * 3600, description="end the stream after this many seconds")]
_SSE = {200: {"content": {"text/event-stream": {"schema": {
    "type": "object", "properties": {"event": {"type": "string"}, "data": {"type": "string"}, "id": {"type": "string"}}}}},
              "description": "server-sent events, one per change"}}
_ENDED = {JobState.succeeded: "job.succeeded", JobState.failed: "job.failed", JobState.canceled: "job.canceled"}
_ENDED_STATES = {state.value for state in _ENDED}


def _snapshot(job: Job) -> dict:
    return {"job_id": job.id, "project_id": job.project_id, "state": job.state.value, "stage": job.current_stage,
            "progress": job.progress, "stage_progress": job.stage_progress or {}, "error": job.error,
            "time": iso_utc(job.updated_at)}


def changes(before: dict | None, now: dict) -> list[str]:
    """The events between two snapshots of one job (``before`` None: the job is new)."""
    if before is None:
        names = ["job.created"]
        if now["state"] == "running" and now["stage"]:
            names.append("stage.started")
    else:
        names = []
        running = now["state"] == "running" and now["stage"]
        if running and (before["state"] != "running" or before["stage"] != now["stage"]):
            names.append("stage.started")
        if int(now["progress"] or 0) != int(before["progress"] or 0) and now["state"] not in _ENDED_STATES:
            names.append("job.progress")
    if now["state"] in _ENDED_STATES and (before is None or before["state"] != now["state"]):
        names.append(_ENDED[JobState(now["state"])])
    return names


def _frame(number: int, name: str, data: dict) -> bytes:
    return f"id: {number}\nevent: {name}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()


def _poll(request: Request, project_id: int, job_id: int | None, since: datetime | None,
          watched: list[int]) -> list[dict]:
    """Snapshots of the jobs to look at: one job, or the project's jobs changed since ``since``, unfinished, or
    ``watched`` (unfinished at the last look: their end is never missed, however late its transaction committed)."""
    with request.app.state.sessions() as session:
        statement = select(Job).where(Job.project_id == project_id)
        if job_id is not None:
            statement = statement.where(Job.id == job_id)
        elif since is not None:
            unfinished = Job.state.in_((JobState.queued, JobState.running))
            statement = statement.where(or_(Job.updated_at >= since, unfinished, Job.id.in_(watched)))
        return [_snapshot(job) for job in session.scalars(statement.order_by(Job.id))]


async def _stream(request: Request, project_id: int, job_id: int | None, timeout: float):
    poll_s = getattr(request.app.state, "event_poll_s", EVENT_POLL_S)
    started = time.monotonic()
    last_sent = started
    number = 0
    known: dict[int, dict] = {}
    since = None
    first = True
    yield b"retry: 2000\n\n"
    while True:
        polled_at = datetime.now(timezone.utc)
        watched = [i for i, snapshot in known.items() if snapshot["state"] not in _ENDED_STATES]
        for now in await run_in_threadpool(_poll, request, project_id, job_id, since, watched):
            before = known.get(now["job_id"])
            if first:  # what was there when the stream opened is its starting point
                names = ["job.state"] if job_id is not None else []
                if job_id is not None and now["state"] in _ENDED_STATES:
                    names.append(_ENDED[JobState(now["state"])])
            else:
                names = changes(before, now)
            for name in names:
                number += 1
                yield _frame(number, name, now)
                last_sent = time.monotonic()
            known[now["job_id"]] = now
        first = False
        # A margin: a row updated just before this poll, whose transaction committed after it, is still seen.
        since = polled_at - timedelta(seconds=max(2.0, 4 * poll_s))
        if job_id is not None and known.get(job_id, {}).get("state") in _ENDED_STATES:
            return
        if time.monotonic() - started > timeout or await request.is_disconnected():
            return
        if time.monotonic() - last_sent > KEEPALIVE_S:
            yield b": keep-alive\n\n"
            last_sent = time.monotonic()
        await asyncio.sleep(poll_s)


def _response(generator) -> StreamingResponse:
    return StreamingResponse(generator, media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def _authorize(request: Request, project_id: int, job_id: int | None) -> None:
    """The viewer check of every project route, in a session of its own that closes before the stream starts:
    a stream lasts minutes, and must not hold one of the request sessions (and their gate) all that time."""
    with request.app.state.sessions() as db:
        caller_access(request, db, project_id, Role.viewer)
        if job_id is not None:
            get_in_project(db, Job, job_id, project_id, "job")


@router.get("/jobs/{job_id}/events", summary="Live progress of one job (server-sent events)", responses=_SSE)
async def job_events(project_id: int, job_id: int, request: Request, timeout: Timeout = 3600):
    await run_in_threadpool(_authorize, request, project_id, job_id)
    return _response(_stream(request, project_id, job_id, timeout))


@router.get("/events", summary="Live progress of every job of the project (server-sent events)", responses=_SSE)
async def project_events(project_id: int, request: Request, timeout: Timeout = 3600):
    await run_in_threadpool(_authorize, request, project_id, None)
    return _response(_stream(request, project_id, None, timeout))
