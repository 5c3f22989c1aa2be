"""Jobs: a run of pipeline stages on one capture, queued for the workers; cancel, restart, rerun."""

from __future__ import annotations

import logging
from datetime import datetime, timezone
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse, Response
from sqlalchemy import select

from phenomvs.errors import PhenoMVSError
from phenomvs.pipeline.jobs import JOB_STAGES, check_stages, default_stages, options_schema, parse_options
from phenomvs.store import jobs as lifecycle
from phenomvs.store.access import Conflict, get_in_project
from phenomvs.store.fastread import read_job_status
from phenomvs.store.models import Artifact, Capture, Job, JobState, Role
from phenomvs.store.queue import queue_for
from phenomvs_api.deps import (
    DB,
    CurrentCaller,
    Member,
    Paging,
    Viewer,
    fast_read,
    fast_reads,
    in_one_trip,
    paginate,
    settings,
)
from phenomvs_api.errors import ApiError, responses
from phenomvs_api.idempotency import Idempotency, created, idempotency, request_digest
from phenomvs_api.schemas import JobCreate, JobOut, OptionsOut, Page, Rerun, StageOut

router = APIRouter(tags=["jobs"], responses=responses(400, 401, 404, 422))
log = logging.getLogger("phenomvs.api")

LOG_TAIL = 50


def _now() -> datetime:
    return datetime.now(timezone.utc)


def job_out(job: Job, position: int | None, log_lines: int = LOG_TAIL) -> JobOut:
    """The answer for ``job`` (a Job, or an object with its attributes), ``position`` queued jobs ahead of it."""
    stage_progress, stage_seconds = job.stage_progress or {}, job.stage_seconds or {}
    return JobOut(
        id=job.id, project_id=job.project_id, capture_id=job.capture_id, state=job.state,
        stages=[StageOut(name=s, queue=queue_for(s), percent=float(stage_progress.get(s, 0.0)),
                         seconds=stage_seconds.get(s)) for s in job.stages],
        current_stage=job.current_stage, percent=float(job.progress or 0.0), queue=lifecycle.waiting_queue(job),
        queue_position=position, options=job.options or {}, attempts=job.attempts or 0,
        cancel_requested=bool(job.cancel_requested), error=job.error,
        log=list(job.log or [])[-log_lines:] if log_lines else [], created_by=job.created_by,
        created_at=job.created_at, started_at=job.started_at, finished_at=job.finished_at, updated_at=job.updated_at)


def _location(job: Job) -> str:
    return f"/api/v1/projects/{job.project_id}/jobs/{job.id}"


def enqueue(request: Request, db, job: Job, idem: Idempotency | None = None) -> None:
    """Hand the committed job to its queue; if the broker is down the job fails with a hint, and 503.

    The create's ``Idempotency-Key`` record (``idem``) is deleted then: it holds the 202 "queued" answer,
    and a retry with the same key must create a job that runs, not replay an answer that is no longer true.
    """
    try:
        from phenomvs.store.queue import enqueue_job
    except ImportError:  # the queue module lands with the workers; until then jobs wait in the database
        log.warning("phenomvs.store.queue is missing: job %s stays queued in the database", job.id)
        return
    try:
        enqueue_job(settings(request), job.id)
    except Exception as exc:  # noqa: BLE001 - any broker failure means the same to the client
        log.error("could not enqueue job %s: %s", job.id, exc)
        db.refresh(job)
        if job.state == JobState.queued:
            job.state = JobState.failed
            job.finished_at = _now()
            job.error = {"code": "broker_unavailable", "message": "the job queue is unavailable",
                         "hint": f"restart the job (POST {_location(job)}/restart) when the service is ready"}
        if idem is not None:
            idem.forget()
        db.commit()
        raise ApiError(503, "unavailable", "the job queue is unavailable; the job was not started",
                       {"job_id": job.id}, headers={"Retry-After": "10"}) from None


@router.get("/options", summary="The JSON schema of job options and the stage names (as NodeODM's /options)",
            response_model=OptionsOut, response_model_by_alias=True)
def get_options(who: CurrentCaller):
    return OptionsOut(stages=list(JOB_STAGES), schema=options_schema())


@router.post("/projects/{project_id}/jobs", status_code=202, response_model=JobOut,
             summary="Queue a job on a capture: 202 and the job, with its Location",
             responses=responses(403, 409, 503))
def create_job(project_id: int, body: JobCreate, request: Request, access: Member, db: DB):
    idem = idempotency(request, db, access.user.id)
    if (replay := idem.replay(request_digest(request, body))) is not None:
        return replay
    capture = get_in_project(db, Capture, body.capture_id, project_id, "capture")
    stages = check_stages(list(body.stages) if body.stages is not None else
                          default_stages(capture.source.value, capture.kind.value), capture.source.value)
    options = parse_options(body.options).model_dump(mode="json")
    if db.scalar(select(Artifact.id).where(Artifact.capture_id == capture.id, Artifact.job_id.is_(None))
                 .limit(1)) is None and ("reconstruct" in stages or capture.source.value == "cloud"):
        if capture.photos_deleted_at is not None and "reconstruct" in stages:
            raise Conflict(f"the photos of capture {capture.id} were deleted on {capture.photos_deleted_at:%Y-%m-%d} "
                           "by the project's retention policy; its reconstruction's results are kept: run "
                           "the later stages alone (stages without 'reconstruct')")
        what = "photos" if capture.source.value == "photos" else "its point cloud"
        raise Conflict(f"capture {capture.id} has no uploads yet: upload {what} first")
    job = Job(project_id=project_id, capture_id=capture.id, created_by=access.user.id, state=JobState.queued,
              stages=stages, options=options, current_stage=None, stage_progress={s: 0.0 for s in stages},
              stage_seconds={}, queue=queue_for(stages[0]), progress=0.0, attempts=0, cancel_requested=False,
              log=[])
    lifecycle.log(job, "job created", stages=stages, by=access.user.id)
    db.add(job)
    db.flush()
    answer = created(202, job_out(job, lifecycle.queue_position(db, job)), idem, _location(job))
    db.commit()
    enqueue(request, db, job, idem)
    return answer


@router.get("/projects/{project_id}/jobs", summary="List jobs, newest first", response_model=Page[JobOut])
def list_jobs(access: Viewer, db: DB, page: Paging,
              state: Annotated[list[JobState] | None, Query(description="only these states (repeat)")] = None,
              capture_id: Annotated[int | None, Query()] = None):
    statement = select(Job).where(Job.project_id == access.project.id)
    if state:
        statement = statement.where(Job.state.in_(state))
    if capture_id is not None:
        statement = statement.where(Job.capture_id == capture_id)
    rows, cursor = paginate(db, statement, Job.id, page, newest_first=True)
    return Page(items=[job_out(j, lifecycle.queue_position(db, j), log_lines=0) for j in rows], next_cursor=cursor)


@router.get("/projects/{project_id}/jobs/{job_id}", summary="Get a job: state, stages, percent, queue position, "
            "log tail, error", response_model=JobOut, responses=responses(403))
async def get_job(project_id: int, job_id: int, request: Request,
                  log: Annotated[int, Query(ge=0, le=1000, description="log entries to include")] = LOG_TAIL):
    # The status poll, the API's hottest route (dashboards poll every job every few seconds). On PostgreSQL the
    # key, the role and the job come in one prepared statement (phenomvs.store.fastread), on the event loop;
    # elsewhere the role check (what `Viewer` does), the job and its JSON in one worker-thread trip.
    if fast_reads(request) is not None:
        async def read_fast(pool, key: str) -> str | None:
            job = await read_job_status(pool, key, project_id, job_id)
            return None if job is None else job_out(job, job.queue_position, log).model_dump_json()

        body = await fast_read(request, read_fast)
    else:
        def read(db, access) -> str:
            job = get_in_project(db, Job, job_id, access.project.id, "job")
            return job_out(job, lifecycle.queue_position(db, job), log).model_dump_json()

        body = await in_one_trip(request, project_id, Role.viewer, read)
    return Response(body, media_type="application/json")


def _accepted(db, job: Job) -> JSONResponse:
    return JSONResponse(jsonable_encoder(job_out(job, lifecycle.queue_position(db, job))), status_code=202,
                        headers={"Location": _location(job)})


@router.post("/projects/{project_id}/jobs/{job_id}/cancel", status_code=202, response_model=JobOut,
             summary="Cancel a job: a queued one at once, a running one at its next check (at once if its "
             "worker has stopped)",
             responses=responses(403, 409))
def cancel_job(job_id: int, request: Request, access: Member, db: DB):
    job = get_in_project(db, Job, job_id, access.project.id, "job")
    if job.state.finished:
        raise Conflict(f"job {job.id} already {job.state.value}")
    lifecycle.request_cancel(db, job, access.user.id, stale_after_s=settings(request).stale_after_s)
    db.commit()
    return _accepted(db, job)


def _requeue(request: Request, db, job: Job, from_index: int, message: str, by: int) -> JSONResponse:
    lifecycle.requeue(job, from_index, message, by)
    db.commit()
    enqueue(request, db, job)
    return _accepted(db, job)


@router.post("/projects/{project_id}/jobs/{job_id}/restart", status_code=202, response_model=JobOut,
             summary="Run a failed or canceled job again from its first stage", responses=responses(403, 409, 503))
def restart_job(job_id: int, request: Request, access: Member, db: DB):
    job = get_in_project(db, Job, job_id, access.project.id, "job")
    if job.state not in (JobState.failed, JobState.canceled):
        raise Conflict(f"job {job.id} is {job.state.value}; only a failed or canceled job restarts "
                       f"(rerun a succeeded one from a stage)")
    return _requeue(request, db, job, 0, "restarted", access.user.id)


@router.post("/projects/{project_id}/jobs/{job_id}/rerun", status_code=202, response_model=JobOut,
             summary="Run a finished job again from a stage, reusing the outputs of the stages before it",
             responses=responses(403, 409, 503))
def rerun_job(job_id: int, body: Rerun, request: Request, access: Member, db: DB):
    job = get_in_project(db, Job, job_id, access.project.id, "job")
    if not job.state.finished:
        raise Conflict(f"job {job.id} is {job.state.value}; cancel it or wait until it finishes")
    if body.from_stage not in job.stages:
        raise PhenoMVSError(f"job {job.id} has no stage {body.from_stage!r}; its stages are {job.stages}")
    index = job.stages.index(body.from_stage)
    unfinished = [s for s in job.stages[:index] if float((job.stage_progress or {}).get(s, 0.0)) < 100.0]
    if unfinished:
        raise Conflict(f"stage {unfinished[0]!r} did not finish, so its outputs cannot be reused: rerun from "
                       f"{unfinished[0]!r}")
    return _requeue(request, db, job, index, f"rerun from {body.from_stage}", access.user.id)
