"""Running one stage of one job: what a worker's task does, as a plain function.

``run_job_stage`` claims the stage (see :func:`phenomvs.store.jobs.claim_stage`), lays out the
stage's inputs, runs :func:`phenomvs.pipeline.jobs.run_stage` with a progress callback and a
cancelation check, stores the outputs under a temporary folder that is renamed when complete,
publishes them to the storage (a no-op on a local directory, an upload on S3) and records artifacts
and observations in one transaction. On S3 the workdir is a fresh local folder per run: the outputs
of earlier stages, made on any machine, are downloaded into it first, and it is removed at the end. A monitor thread writes the heartbeat
and progress every :data:`~phenomvs.store.jobs.HEARTBEAT_S` seconds and reads the cancel flag.
"""

from __future__ import annotations

import hashlib
import logging
import mimetypes
import os
import shutil
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import select
from sqlalchemy.exc import OperationalError

from phenomvs.errors import PhenoMVSError
from phenomvs.pipeline.jobs import CanceledError, StageContext, parse_options, run_stage
from phenomvs.pipeline.outputs import PLANT_OUTPUTS
from phenomvs.store import jobs
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Artifact, CaptureSource, Job
from phenomvs.store.queue import SOFT_LIMIT_MARGIN_S
from phenomvs.store.settings import ServiceSettings
from phenomvs.store.storage import StorageError, open_storage

logger = logging.getLogger("phenomvs.worker")

#: Exceptions worth a retry with backoff: the database or broker was briefly away.
TRANSIENT = (OperationalError, ConnectionError, TimeoutError)

#: Input artifacts of a capture, by their ``kind``.
PHOTO_KINDS = ("photo",)
CLOUD_KINDS = ("cloud",)


class TransientError(Exception):
    """A stage failed for a reason that may go away (database or broker unreachable): retry it."""


@dataclass(frozen=True)
class StageRun:
    claim: jobs.Claim
    next_stage: str | None = None


class Runner:
    """Runs stages for one worker process; holds its database engine and storage."""

    def __init__(self, settings: ServiceSettings, worker: str | None = None) -> None:
        self.settings = settings
        self.worker = worker or f"{os.uname().nodename}:{os.getpid()}"
        self.engine = make_engine(settings.database_url)
        self.sessions = session_factory(self.engine)
        self.storage = open_storage(settings)
        # Uploaded inputs downloaded from a remote store, reused by later jobs on the same capture.
        self.input_cache = settings.state_dir / "cache"
        # How long a silent worker is trusted with its stage, and a queued job with an empty queue (s).
        self.stale_after_s, self.queued_grace_s = settings.stale_after_s, settings.queued_grace_s

    # ----------------------------------------------------------------- one stage

    def run(self, job_id: int, stage: str) -> StageRun:
        try:
            with transaction(self.sessions) as session:
                claim = jobs.claim_stage(session, job_id, stage, self.worker, stale_after_s=self.stale_after_s,
                                         max_stage_kills=self.settings.max_stage_kills)
                if claim is not jobs.Claim.run:
                    following = jobs.next_stage(session.get(Job, job_id)) if claim is jobs.Claim.done else None
                    logger.info("stage %s not run: %s", stage, claim.value, extra={"job_id": job_id})
                    return StageRun(claim, following)
                plan = self._plan(session, session.get(Job, job_id))
        except TRANSIENT as exc:
            raise TransientError(str(exc)) from exc

        logger.info("stage %s started", stage, extra={"job_id": job_id, "stage": stage})
        started = time.monotonic()
        monitor = _Monitor(self, job_id, stage)
        monitor.start()
        partial = workdir = None
        try:
            # Outside the claim's transaction: on S3, laying out the inputs downloads them.
            workdir = self.storage.work_dir(plan["prefix"])
            _remove_stale_partials(workdir, stage)
            context_data = self._lay_out(plan, workdir)
            partial = context_data["workdir"] / f".{stage}.partial-{uuid.uuid4().hex[:8]}"
            context = StageContext(inputs=context_data["inputs"], workdir=context_data["workdir"],
                                   options=context_data["options"], kind=context_data["kind"], output=partial,
                                   progress=monitor.report, should_cancel=monitor.canceled)
            output = run_stage(stage, context)
            monitor.stop()
            if not self._owns(job_id):  # checked before the rename too: never replace the new worker's outputs
                logger.warning("stage %s finished but the job was taken over", stage, extra={"job_id": job_id})
                return StageRun(jobs.Claim.busy)
            final = context_data["workdir"] / stage
            if final.exists():
                shutil.rmtree(final)
            os.replace(partial, final)
            self.storage.publish(f"{context_data['prefix']}/{stage}", final)
            with transaction(self.sessions) as session:
                job = session.get(Job, job_id, with_for_update=True)
                if job.worker != self.worker:  # a new worker took over while this one was stalled
                    logger.warning("stage %s finished but the job was taken over", stage, extra={"job_id": job_id})
                    return StageRun(jobs.Claim.busy)
                artifacts = [self._artifact(job, stage, context_data["prefix"], partial, final, path)
                             for path in output.files]
                following = jobs.complete_stage(session, job, stage, artifacts, output.result,
                                                time.monotonic() - started)
            logger.info("stage %s finished", stage, extra={"job_id": job_id, "stage": stage})
            return StageRun(jobs.Claim.run, following)
        except CanceledError:
            # The monitor says "stop" on a cancel and also when the job is no longer this worker's (this one
            # stalled past the stale heartbeat and another took the stage over, or the job was ended meanwhile):
            # only the first is a cancel to record; the other run is left alone.
            if self._end(job_id, lambda s: jobs.cancel_running(s, job_id, worker=self.worker)) is False:
                logger.warning("stage %s stopped: the job was taken over or has ended", stage,
                               extra={"job_id": job_id})
                return StageRun(jobs.Claim.busy)
            return StageRun(jobs.Claim.canceled)
        except SoftTimeLimitExceeded:
            # Before the generic handler: running out of time is the job's size, not a bug to report.
            limit = self.settings.job_time_limit_s
            soft = max(limit - SOFT_LIMIT_MARGIN_S, 1)
            message = f"the {stage} stage ran past its time limit ({soft} s)"
            hint = (f"raise PHENOMVS_JOB_TIME_LIMIT_S on the workers (now {limit} s; the stage is stopped "
                    f"{SOFT_LIMIT_MARGIN_S} s before it) or {jobs.lighter_stage(stage)}; then rerun "
                    f"the job from {stage}")
            self._end(job_id, lambda s: jobs.fail_job(s, job_id, "time_limit", message, hint, worker=self.worker))
            return StageRun(jobs.Claim.finished)
        except StorageError as exc:
            reason = str(exc)
            if isinstance(exc, ConnectionError):  # the store did not answer: another try may get through
                self._end(job_id, lambda s: jobs.release_for_retry(s, job_id, stage, reason, worker=self.worker))
                raise TransientError(reason) from exc
            self._end(job_id, lambda s: jobs.fail_job(s, job_id, "storage", reason, STORAGE_HINT, worker=self.worker))
            return StageRun(jobs.Claim.finished)
        except PhenoMVSError as exc:
            message = str(exc)
            self._end(job_id, lambda s: jobs.fail_job(s, job_id, "bad_input", message, _hint(stage),
                                                      worker=self.worker))
            return StageRun(jobs.Claim.finished)
        except TRANSIENT as exc:
            reason = str(exc)
            self._end(job_id, lambda s: jobs.release_for_retry(s, job_id, stage, reason, worker=self.worker))
            raise TransientError(reason) from exc
        except Exception as exc:
            logger.exception("stage %s crashed", stage, extra={"job_id": job_id, "stage": stage})
            message = f"{stage} stopped on an internal error ({type(exc).__name__}: {exc})"
            self._end(job_id, lambda s: jobs.fail_job(s, job_id, "internal", message,
                                                      "report it with the job id; rerun the stage to try again",
                                                      worker=self.worker))
            return StageRun(jobs.Claim.finished)
        finally:
            monitor.stop()
            if partial is not None:
                shutil.rmtree(partial, ignore_errors=True)
            if workdir is not None:
                self.storage.release_work(workdir)

    def _end(self, job_id: int, write):
        """Record how a stage ended and return what ``write`` returns (None if the database is away: then the
        orphan sweep runs the stage again)."""
        try:
            with transaction(self.sessions) as session:
                return write(session)
        except TRANSIENT:
            logger.warning("could not record the end of the stage", extra={"job_id": job_id})
            return None

    def _owns(self, job_id: int) -> bool:
        with self.sessions() as session:
            job = session.get(Job, job_id)
            return job is not None and job.worker == self.worker

    def _plan(self, session, job: Job) -> dict:
        """What the stage reads, from the database: the job's storage prefix and options, whether the capture
        is of photos, its kind (plant or fruit), and its uploaded inputs as ``(name, key)`` in upload order."""
        capture = job.capture
        kinds = PHOTO_KINDS if capture.source == CaptureSource.photos else CLOUD_KINDS
        rows = session.scalars(select(Artifact).where(Artifact.capture_id == capture.id, Artifact.job_id.is_(None),
                                                      Artifact.kind.in_(kinds))).all()
        uploads = [(row.name, row.path) for row in sorted(rows, key=lambda artifact: artifact.id)]
        return {"prefix": f"projects/{job.project_id}/jobs/{job.id}", "options": parse_options(job.options),
                "photos": capture.source == CaptureSource.photos, "kind": capture.kind.value, "uploads": uploads}

    def _lay_out(self, plan: dict, workdir: Path) -> dict:
        """The stage's inputs: the capture's uploads as a folder (photos) or a file (cloud), and the workdir
        with the outputs of earlier stages (downloaded first where the storage is remote)."""
        self.storage.materialize(plan["prefix"], workdir)
        uploads = plan["uploads"]
        if plan["photos"] or len(uploads) > 1:
            # Photos keep their group folders (upper/, lower/); a fruit's two clouds keep their order (A, B).
            # Links, not copies.
            inputs = workdir / "inputs"
            if inputs.exists():
                shutil.rmtree(inputs)
            for index, (name, key) in enumerate(uploads):
                link = inputs / (name if plan["photos"] else f"{index}_{name}")
                link.parent.mkdir(parents=True, exist_ok=True)
                link.symlink_to(self._local_input(key))
        else:
            inputs = self._local_input(uploads[0][1]) if uploads else workdir / "no-cloud-uploaded"
        return {"inputs": inputs, "workdir": workdir, "prefix": plan["prefix"], "options": plan["options"],
                "kind": plan["kind"]}

    def _local_input(self, key: str) -> Path:
        """A local file of an uploaded input; a missing one is the capture's problem, told as such."""
        try:
            return self.storage.local_path(key, self.input_cache)
        except FileNotFoundError:
            raise PhenoMVSError(f"the uploaded file {key} is missing from storage; upload it again") from None

    def _artifact(self, job: Job, stage: str, prefix: str, partial: Path, final: Path, path: Path) -> Artifact:
        relative = Path(path).relative_to(partial) if Path(path).is_relative_to(partial) else Path(path).name
        stored = final / relative
        key = f"{prefix}/{stage}/{Path(relative).as_posix()}"
        kind, media_type = PLANT_OUTPUTS.get(stored.name, (None, None))
        if kind is None:
            kind = {"cloud.ply": "dense_cloud", "report.json": "report", "cameras.json": "cameras"}.get(
                stored.name, Path(stored.name).stem)
            media_type = mimetypes.guess_type(stored.name)[0] or "application/octet-stream"
        return Artifact(project_id=job.project_id, capture_id=job.capture_id, job_id=job.id, stage=stage, kind=kind,
                        name=relative.as_posix(), path=key, media_type=media_type, size=stored.stat().st_size,
                        sha256=_sha256(stored))

    # --------------------------------------------------------------- recovery

    def orphaned(self) -> list[tuple[int, str]]:
        from phenomvs.store.queue import queue_depths

        empty = {queue for queue, depth in queue_depths(self.settings).items() if depth == 0}
        with self.sessions() as session:
            return jobs.orphaned_jobs(session, empty, stale_after_s=self.stale_after_s,
                                      queued_grace_s=self.queued_grace_s)

    def end_abandoned_cancels(self) -> list[int]:
        """End the jobs whose cancel nobody will act on (their worker died); see :func:`jobs.end_abandoned_cancels`."""
        with transaction(self.sessions) as session:
            return jobs.end_abandoned_cancels(session, stale_after_s=self.stale_after_s)


class _Monitor(threading.Thread):
    """Writes heartbeat and progress of a running stage; reads the cancel flag."""

    def __init__(self, runner: Runner, job_id: int, stage: str) -> None:
        super().__init__(name=f"monitor-{job_id}", daemon=True)
        self.runner, self.job_id, self.stage = runner, job_id, stage
        self.fraction: float | None = None
        self.cancel = False
        self.halt = threading.Event()

    def report(self, fraction: float) -> None:
        self.fraction = fraction

    def canceled(self) -> bool:
        return self.cancel

    def run(self) -> None:
        while not self.halt.wait(jobs.HEARTBEAT_S):
            try:
                with transaction(self.runner.sessions) as session:
                    self.cancel = jobs.beat(session, self.job_id, self.runner.worker, self.stage, self.fraction)
            except TRANSIENT:  # the database is away for a moment: the next beat tries again
                logger.warning("heartbeat failed", extra={"job_id": self.job_id})

    def stop(self) -> None:
        self.halt.set()


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


STORAGE_HINT = "check STORAGE_URL, the bucket and the credentials of the worker; then rerun the stage"


def _remove_stale_partials(workdir: Path, stage: str) -> None:
    """Remove the ``.{stage}.partial-*`` folders that killed runs of the stage left in the job's folder.

    A worker killed with SIGKILL (hard time limit, OOM) runs no ``finally``; on a reconstruction such a
    folder holds gigabytes of depth maps. Only a worker that has claimed the stage calls this, so any
    earlier run's owner is dead or has lost the stage (its outputs would be dropped anyway).
    """
    for stale in workdir.glob(f".{stage}.partial-*"):
        logger.info("removing %s, left by a run of stage %s that was stopped", stale.name, stage)
        shutil.rmtree(stale, ignore_errors=True)


def _hint(stage: str) -> str:
    return {"reconstruct": "check the photos (overlap, focus, texture) or upload a point cloud instead",
            "traits": "check that the cloud is of one plant, in metres, with some ground around the pot",
            "fruit": "check that the cloud is of one fruit on a table"}.get(stage, "check the capture's uploads")
