"""The worker's one task: run a stage of a job, then queue the next. All the work is in the core."""

from __future__ import annotations

import logging
from functools import lru_cache

from phenomvs.store.queue import RUN_STAGE, send_stage
from phenomvs.store.runner import Runner, TransientError
from phenomvs_worker.app import app, settings

logger = logging.getLogger("phenomvs.worker")

#: Retries of a stage after a transient error, with exponential backoff (s) capped at 5 minutes.
MAX_RETRIES = 8


@lru_cache(maxsize=1)
def runner() -> Runner:
    return Runner(settings)


@app.task(name=RUN_STAGE, bind=True, acks_late=True, reject_on_worker_lost=True, max_retries=MAX_RETRIES)
def run_stage(self, job_id: int, stage: str) -> None:
    try:
        outcome = runner().run(job_id, stage)
    except TransientError as exc:
        raise self.retry(exc=exc, countdown=min(2 ** self.request.retries * 5, 300)) from exc
    if outcome.next_stage is not None:
        send_stage(settings, job_id, outcome.next_stage)


def sweep_orphans() -> None:
    """End the canceled jobs whose worker died, and queue again the stages of jobs whose worker died or whose
    message was lost."""
    try:
        for job_id in runner().end_abandoned_cancels():
            logger.warning("canceled a job whose worker had stopped", extra={"job_id": job_id})
        for job_id, stage in runner().orphaned():
            logger.warning("re-queueing stage %s of an orphaned job", stage, extra={"job_id": job_id})
            send_stage(settings, job_id, stage)
    except Exception:  # the database or broker is away: the next sweep tries again
        logger.exception("orphan sweep failed")
