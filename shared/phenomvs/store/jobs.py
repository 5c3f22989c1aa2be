"""A job's life in the database: claiming a stage, progress, completion, failure, cancelation.

These functions are the only writers of a job's state on the worker side. They are written so
that any message may arrive twice (a redelivered or re-sent stage): a stage that has completed is
not run again, a stage that a live worker is running is left to it, and a stage whose worker died
(its heartbeat is stale) is taken over.
"""

from __future__ import annotations

import enum
import math
from datetime import datetime, timedelta, timezone

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from phenomvs.store.models import Artifact, Job, JobState, Observation, utcnow
from phenomvs.store.queue import queue_for

#: How often a running stage's worker writes its heartbeat (s), and when a heartbeat counts as stale.
HEARTBEAT_S = 2.0
STALE_AFTER_S = 20.0
#: Entries kept in ``Job.log``.
LOG_TAIL = 200
#: Share of a job's time each stage takes, for the overall percent.
STAGE_WEIGHTS = {"reconstruct": 0.9, "traits": 0.1, "fruit": 0.1}
#: Workers a stage may lose (killed by the hard time limit or the OOM killer, a crash in native code) before
#: the job fails instead of being handed to yet another worker (ServiceSettings.max_stage_kills).
MAX_STAGE_KILLS = 3


class Claim(str, enum.Enum):
    run = "run"  # this worker runs the stage now
    done = "done"  # the stage has completed before: go on with the next one
    busy = "busy"  # a live worker is running it
    finished = "finished"  # the job has ended (succeeded, failed, canceled) or is gone
    canceled = "canceled"  # cancelation was asked for before the stage started: the job is now canceled
    stale = "stale"  # the message is for a stage that is not the job's next one


def next_stage(job: Job) -> str | None:
    """The first of the job's stages that has not completed."""
    for stage in job.stages:
        if (job.stage_progress or {}).get(stage, 0) < 100:
            return stage
    return None


def waiting_queue(job: Job) -> str:
    """The queue of the stage the job runs next (the ``queue`` column can lag behind while a worker advances)."""
    return queue_for(job.current_stage or next_stage(job) or job.stages[0])


def queue_position(session: Session, job: Job) -> int | None:
    """Queued jobs ahead of ``job`` in :func:`waiting_queue`; None unless it is queued itself."""
    if job.state != JobState.queued:
        return None
    return session.scalar(select(func.count()).select_from(Job).where(
        Job.state == JobState.queued, Job.queue == waiting_queue(job), Job.id < job.id))


def log(job: Job, message: str, level: str = "info", **fields) -> None:
    entry = {"time": utcnow().isoformat(), "level": level, "message": message, **fields}
    job.log = [*(job.log or [])[-(LOG_TAIL - 1):], entry]


def _aware(moment: datetime | None) -> datetime | None:
    # SQLite gives back naive datetimes for timezone-aware columns; they were stored as UTC.
    if moment is not None and moment.tzinfo is None:
        return moment.replace(tzinfo=timezone.utc)
    return moment


def _alive(job: Job, now: datetime, stale_after_s: float) -> bool:
    """Whether the job's worker wrote its heartbeat within ``stale_after_s``."""
    heartbeat = _aware(job.heartbeat_at)
    return heartbeat is not None and now - heartbeat < timedelta(seconds=stale_after_s)


def claim_stage(session: Session, job_id: int, stage: str, worker: str, now: datetime | None = None,
                stale_after_s: float = STALE_AFTER_S, max_stage_kills: int = MAX_STAGE_KILLS) -> Claim:
    """Decide, under a row lock, whether ``worker`` runs ``stage`` of job ``job_id``; mark it running if so.

    Taking a stage over from a dead worker counts a kill; the ``max_stage_kills``-th ends the job as failed,
    since a stage that kills every worker it lands on (time limit, memory) would otherwise be retried forever.
    """
    now = now or utcnow()
    job = session.get(Job, job_id, with_for_update=True)
    if job is None or job.state.finished:
        return Claim.finished
    alive = _alive(job, now, stale_after_s)
    if job.state == JobState.running and job.worker not in (None, worker) and alive:
        return Claim.busy  # its worker also handles a cancel request
    if job.cancel_requested:
        _end(job, JobState.canceled, now)
        log(job, "canceled before stage started", stage=stage)
        return Claim.canceled
    if stage not in job.stages:
        return Claim.stale
    if (job.stage_progress or {}).get(stage, 0) >= 100:
        return Claim.done
    if next_stage(job) != stage:
        return Claim.stale
    if job.state == JobState.running and job.current_stage == stage:
        kills = job.stage_kills = (job.stage_kills or 0) + 1
        log(job, "taking over the stage from a worker that stopped", "warning", stage=stage, previous=job.worker,
            stopped_workers=kills)
        if kills >= max_stage_kills:
            _fail(job, "stage_killed_worker",
                  f"the {stage} stage stopped its worker {kills} times: time limit or memory (the worker was "
                  "killed while it ran the stage, by the hard time limit, the out-of-memory killer or a crash)",
                  _kill_hint(stage), now)
            return Claim.finished
    job.state = JobState.running
    job.current_stage = stage
    job.worker = worker
    job.heartbeat_at = now
    job.attempts = (job.attempts or 0) + 1
    job.started_at = job.started_at or now
    job.error = None
    # The stage's percent is kept, not reset: a new worker starts from 0, but what the job reports never goes
    # back (set_progress keeps the larger value); only a restart or rerun (requeue) starts it over.
    job.stage_progress = {stage: 0.0, **(job.stage_progress or {})}
    log(job, "stage started", stage=stage, worker=worker, attempt=job.attempts)
    return Claim.run


def lighter_stage(stage: str) -> str:
    """How to make a stage need less time and memory (part of the hints of the time and memory errors)."""
    if stage == "reconstruct":
        return "downscale the photos: lower options.reconstruct.working_size or dense_size"
    return "upload a smaller or thinned point cloud"


def _kill_hint(stage: str) -> str:
    return (f"give the workers of the {stage} stage more memory or a longer PHENOMVS_JOB_TIME_LIMIT_S, or "
            f"{lighter_stage(stage)}; then rerun the job from {stage}")


def beat(session: Session, job_id: int, worker: str, stage: str, fraction: float | None) -> bool:
    """Write the heartbeat (and progress) of a running stage; returns whether cancelation was asked for."""
    job = session.get(Job, job_id)
    if job is None or job.worker != worker or job.current_stage != stage:
        return True  # the job is gone or another worker has it: stop
    job.heartbeat_at = utcnow()
    if fraction is not None:
        set_progress(job, stage, fraction)
    return bool(job.cancel_requested)


def set_progress(job: Job, stage: str, fraction: float) -> None:
    """Stage percent and overall percent, both never decreasing within a run."""
    fraction = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
    progress = dict(job.stage_progress or {})
    # 99.9 at most until the stage has completed: 100 means its outputs are stored.
    progress[stage] = max(progress.get(stage, 0.0), round(min(100 * fraction, 99.9), 1))
    job.stage_progress = progress
    job.progress = max(job.progress or 0.0, overall_progress(job.stages, progress))


def overall_progress(stages: list[str], stage_progress: dict) -> float:
    weights = [STAGE_WEIGHTS.get(stage, 0.1) for stage in stages]
    done = sum(w * min(stage_progress.get(stage, 0.0), 100.0) for w, stage in zip(weights, stages))
    return round(done / sum(weights), 1) if weights else 0.0


def complete_stage(session: Session, job: Job, stage: str, artifacts: list[Artifact], result: dict | None,
                   seconds: float) -> str | None:
    """Record a stage's outputs (replacing those of an earlier run) and return the next stage, if any."""
    session.execute(delete(Artifact).where(Artifact.job_id == job.id, Artifact.stage == stage))
    session.add_all(artifacts)
    if result is not None:
        replace_observations(session, job, result)
    job.stage_progress = {**(job.stage_progress or {}), stage: 100.0}
    job.stage_seconds = {**(job.stage_seconds or {}), stage: round(seconds, 3)}
    job.progress = max(job.progress or 0.0, overall_progress(job.stages, job.stage_progress))
    log(job, "stage finished", stage=stage, seconds=round(seconds, 3), artifacts=len(artifacts))
    job.stage_kills = 0
    following = next_stage(job)
    if following is None:
        _end(job, JobState.succeeded, utcnow())
        job.progress = 100.0
    else:
        job.state = JobState.queued
        job.current_stage = following
        job.queue = queue_for(following)
        job.worker = None
    return following


def _owned_by(job: Job | None, worker: str | None) -> bool:
    """Whether the job is live and still ``worker``'s (any live job when ``worker`` is None).

    A worker that stalled past the stale heartbeat has lost its stage to another worker; what it then
    records (a cancel read as "stop", a failure, a retry) must not end the run that the other worker has.
    """
    return job is not None and not job.state.finished and (worker is None or job.worker == worker)


def fail_job(session: Session, job_id: int, code: str, message: str, hint: str | None = None, *,
             worker: str | None = None) -> bool:
    """End the job as failed with an error a person can act on; returns whether it did (see :func:`_owned_by`)."""
    job = session.get(Job, job_id)
    if not _owned_by(job, worker):
        return False
    _fail(job, code, message, hint, utcnow())
    return True


def _fail(job: Job, code: str, message: str, hint: str | None, now: datetime) -> None:
    job.error = {"code": code, "message": message, "hint": hint, "stage": job.current_stage}
    log(job, message, "error", stage=job.current_stage, code=code)
    _end(job, JobState.failed, now)


def cancel_running(session: Session, job_id: int, *, worker: str | None = None) -> bool:
    """End a running job as canceled; returns whether it did (a worker that was taken over cancels nothing)."""
    job = session.get(Job, job_id)
    if not _owned_by(job, worker):
        return False
    log(job, "canceled", stage=job.current_stage)
    _end(job, JobState.canceled, utcnow())
    return True


def release_for_retry(session: Session, job_id: int, stage: str, reason: str, *, worker: str | None = None) -> bool:
    """Give a stage back after a transient error: queued again, its attempt counted."""
    job = session.get(Job, job_id)
    if not _owned_by(job, worker):
        return False
    job.state = JobState.queued
    job.worker = None
    log(job, f"transient error, retrying: {reason}", "warning", stage=stage)
    return True


def request_cancel(session: Session, job: Job, by: int | None, now: datetime | None = None,
                   stale_after_s: float = STALE_AFTER_S) -> None:
    """Cancel a live job: a queued one at once; a running one at its worker's next check (between and inside
    stages); a running one whose worker has stopped (stale heartbeat) at once, since nobody is left to check."""
    now = now or utcnow()
    session.refresh(job, with_for_update=True)  # a worker may be claiming it at this moment
    job.cancel_requested = True
    if job.state == JobState.queued:
        _end(job, JobState.canceled, now)
        log(job, "canceled while queued", by=by)
    elif job.heartbeat_at is not None and not _alive(job, now, stale_after_s):
        # (Without any heartbeat nobody has claimed the stage yet, whatever the state says: the sweep decides.)
        log(job, "canceled; its worker had stopped", stage=job.current_stage, by=by, previous=job.worker)
        _end(job, JobState.canceled, now)
    else:
        log(job, "cancel requested", by=by)


def end_abandoned_cancels(session: Session, now: datetime | None = None,
                          stale_after_s: float = STALE_AFTER_S) -> list[int]:
    """End as canceled the jobs whose cancel nobody will act on; returns their ids.

    These are running jobs with a stale heartbeat (the worker died after the cancel was asked for), and
    queued ones (the cancel came while a stage was completing, and the next stage's message is lost or
    late). :func:`orphaned_jobs` sends no message for them, and without a message no claim cancels them.
    """
    now = now or utcnow()
    pending = select(Job).where(Job.cancel_requested.is_(True), Job.state.in_([JobState.running, JobState.queued]))
    ended = []
    for job in session.scalars(pending.order_by(Job.id).with_for_update()):
        if job.state == JobState.running and _alive(job, now, stale_after_s):
            continue  # its worker reads the flag at its next heartbeat
        log(job, "canceled; its worker had stopped" if job.state == JobState.running else "canceled while queued",
            stage=job.current_stage, previous=job.worker)
        _end(job, JobState.canceled, now)
        ended.append(job.id)
    return ended


def requeue(job: Job, from_index: int, message: str, by: int | None) -> None:
    """Queue a finished job again from its stage ``from_index`` (restart: 0; rerun: a later one): the stages
    from there on start over, those before it keep their outputs. The caller commits and enqueues."""
    progress = dict(job.stage_progress or {})
    seconds = dict(job.stage_seconds or {})
    for stage in job.stages[from_index:]:
        progress[stage] = 0.0
        seconds.pop(stage, None)
    job.stage_progress, job.stage_seconds = progress, seconds
    job.progress = overall_progress(job.stages, progress)  # a new run: it may go down once, here
    job.state = JobState.queued
    job.current_stage = job.stages[from_index] if from_index else None
    job.queue = queue_for(job.stages[from_index])
    job.error = None
    job.cancel_requested = False
    job.attempts = 0
    job.started_at = None if from_index == 0 else job.started_at
    job.finished_at = None
    job.stage_kills = 0  # a restart gives every stage its full number of tries
    log(job, message, by=by)


def _end(job: Job, state: JobState, now: datetime) -> None:
    job.state = state
    job.finished_at = now
    job.worker = None
    job.heartbeat_at = None


def orphaned_jobs(session: Session, empty_queues: set[str], now: datetime | None = None,
                  stale_after_s: float = STALE_AFTER_S, queued_grace_s: float = 60.0) -> list[tuple[int, str]]:
    """Jobs whose message is lost: running with a stale heartbeat (its worker was killed), or queued
    on a queue that holds no message at all (the broker lost it, e.g. a restarted Redis).

    Re-sending their next stage is safe: :func:`claim_stage` ignores duplicates.
    """
    now = now or utcnow()
    found = []
    running_or_queued = select(Job).where(Job.state.in_([JobState.running, JobState.queued])).order_by(Job.id)
    for job in session.scalars(running_or_queued):
        stage = next_stage(job)
        if stage is None or job.cancel_requested:
            continue
        if job.state == JobState.running:
            heartbeat = _aware(job.heartbeat_at)
            if heartbeat is None or now - heartbeat >= timedelta(seconds=stale_after_s):
                found.append((job.id, stage))
        elif queue_for(stage) in empty_queues and now - _aware(job.updated_at) >= timedelta(seconds=queued_grace_s):
            found.append((job.id, stage))
    return found


# ------------------------------------------------------------------ observations

#: Units of the per-leaf and per-fruit values and of the fruit traits (TRAITS.md).
ELEMENT_UNITS = {
    "length": "m", "width": "m", "area": "m²", "insertion_height": "m", "inclination": "deg", "azimuth": "deg",
    "vertical_diameter": "m", "transverse_diameter": "m", "fruit_shape_index": "1",
}
FRUIT_UNITS = {"fruit_volume": "m³", "fruit_area": "m²", "vertical_diameter": "m", "transverse_diameter": "m",
               "fruit_shape_index": "1"}


def observation_rows(result: dict) -> list[tuple[str, int, float, str]]:
    """``(trait, element, value, unit)`` for every measured number of a TRAITS.md result object.

    Scalars have element 0; lists one row per element; ``leaves`` and ``fruits`` give
    ``leaves.<key>`` / ``fruits.<key>`` rows with the leaf's or fruit's index as element.
    Nulls (traits that could not be measured) give no row.
    """
    from phenomvs.traits.result import TRAIT_UNITS

    units = {**TRAIT_UNITS, **FRUIT_UNITS}
    rows: list[tuple[str, int, float, str]] = []
    for trait, unit in units.items():
        value = result.get(trait)
        if isinstance(value, list):
            rows.extend((trait, i, float(v), unit) for i, v in enumerate(value) if _number(v))
        elif _number(value):
            rows.append((trait, 0, float(value), unit))
    for group in ("leaves", "fruits"):
        for index, item in enumerate(result.get(group) or []):
            for key, unit in ELEMENT_UNITS.items():
                if _number(item.get(key)):
                    rows.append((f"{group}.{key}", index, float(item[key]), unit))
    return rows


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def replace_observations(session: Session, job: Job, result: dict) -> int:
    """Replace the capture's observations by those of ``result`` (one row per capture, trait, element)."""
    capture = job.capture
    session.execute(delete(Observation).where(Observation.capture_id == capture.id))
    rows = observation_rows(result)
    session.add_all(Observation(project_id=job.project_id, plant_id=capture.plant_id, capture_id=capture.id,
                                job_id=job.id, captured_at=capture.captured_at, trait=trait, element=element,
                                value=value, unit=unit) for trait, element, value, unit in rows)
    return len(rows)
