"""Storage used per project, quotas, and the retention policy that frees space once a job has succeeded.

A project's usage is the sum of its artifacts' sizes: uploads (photos, clouds) and the stage outputs a job
recorded. Two policies free space without losing results: a capture's photos go ``photo_retention_days``
after a job reconstructed it successfully (its cloud, traits and observations stay), and a succeeded job's
intermediate files (what no artifact names: depth maps, feature databases, sparse models in its working
folder) go ``intermediate_retention_days`` after it finished. ``None`` keeps things for ever.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session, sessionmaker

from phenomvs.store.db import transaction
from phenomvs.store.models import Artifact, Capture, CaptureSource, IdempotencyRecord, Job, JobState, Project, utcnow
from phenomvs.store.times import as_utc
from phenomvs.store.uploads import UploadTooLarge


class QuotaExceeded(UploadTooLarge):
    """An upload that would take the project past its quota."""

    code = "quota_exceeded"


def human_bytes(n: int) -> str:
    """``n`` bytes as a short text in binary units (``1.5 GiB``)."""
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(value) < 1024 or unit == "TiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    raise AssertionError("unreachable")


def project_usage(session: Session, project_id: int) -> dict:
    """Bytes and files of the project's artifacts: ``{"bytes", "files", "by_kind": {kind: {"bytes", "files"}}}``."""
    rows = session.execute(select(Artifact.kind, func.coalesce(func.sum(Artifact.size), 0), func.count())
                           .where(Artifact.project_id == project_id).group_by(Artifact.kind)).all()
    by_kind = {kind: {"bytes": int(size), "files": int(count)} for kind, size, count in rows}
    return {"bytes": sum(v["bytes"] for v in by_kind.values()), "files": sum(v["files"] for v in by_kind.values()),
            "by_kind": by_kind}


def check_quota(session: Session, project: Project, incoming_bytes: int) -> None:
    """Raise :class:`QuotaExceeded` when ``incoming_bytes`` more would take ``project`` past its quota."""
    if project.quota_bytes is None:
        return
    used = project_usage(session, project.id)["bytes"]
    if used + incoming_bytes > project.quota_bytes:
        raise QuotaExceeded(
            f"this upload ({human_bytes(incoming_bytes)}) would take project {project.id} past its quota of "
            f"{human_bytes(project.quota_bytes)} ({human_bytes(used)} used): delete captures it no longer needs, "
            "shorten its retention, or ask a superuser for a larger quota")


@dataclass
class SweepReport:
    """What one :func:`sweep` deleted."""

    photo_captures: int = 0
    photos: int = 0
    photo_bytes: int = 0
    jobs: int = 0
    intermediate_files: int = 0
    intermediate_bytes: int = 0


def photos_due(session: Session, now: datetime) -> list[tuple[Capture, list[Artifact]]]:
    """Photo captures whose photos the policy deletes now, with those photo rows.

    Due: the project keeps photos ``photo_retention_days``, a job with a ``reconstruct`` stage succeeded on
    the capture at least that long ago, and no job on it is queued or running (it may be reading them).
    """
    candidates = session.execute(
        select(Capture, Project.photo_retention_days).join(Project, Project.id == Capture.project_id).where(
            Project.photo_retention_days.is_not(None), Capture.source == CaptureSource.photos,
            Capture.photos_deleted_at.is_(None))).all()
    due = []
    for capture, days in candidates:
        jobs = list(session.scalars(select(Job).where(Job.capture_id == capture.id)))
        if any(job.state in (JobState.queued, JobState.running) for job in jobs):
            continue
        cutoff = now - timedelta(days=days)
        if not any(job.state == JobState.succeeded and "reconstruct" in (job.stages or [])
                   and job.finished_at is not None and as_utc(job.finished_at) <= cutoff for job in jobs):
            continue
        photos = list(session.scalars(select(Artifact).where(Artifact.capture_id == capture.id,
                                                             Artifact.job_id.is_(None), Artifact.kind == "photo")))
        due.append((capture, photos))
    return due


def jobs_due(session: Session, now: datetime) -> list[Job]:
    """Succeeded jobs whose intermediate files the policy deletes now."""
    rows = session.execute(
        select(Job, Project.intermediate_retention_days).join(Project, Project.id == Job.project_id).where(
            Project.intermediate_retention_days.is_not(None), Job.state == JobState.succeeded,
            Job.finished_at.is_not(None), Job.intermediates_deleted_at.is_(None))).all()
    return [job for job, days in rows if as_utc(job.finished_at) <= now - timedelta(days=days)]


def sweep(sessions: sessionmaker[Session], storage, now: datetime | None = None) -> SweepReport:
    """Apply every project's retention policy once; rows first, then files (a crash between them leaves
    orphan files, never rows whose files are gone)."""
    now = now or utcnow()
    report = SweepReport()
    doomed: list[str] = []
    with transaction(sessions) as session:
        for capture, photos in photos_due(session, now):
            doomed += [photo.path for photo in photos]
            report.photo_captures += 1
            report.photos += len(photos)
            report.photo_bytes += sum(photo.size for photo in photos)
            for photo in photos:
                session.delete(photo)
            capture.photos_deleted_at = now
    for key in doomed:
        storage.delete(key)

    with transaction(sessions) as session:
        for job in jobs_due(session, now):
            kept = set(session.scalars(select(Artifact.path).where(Artifact.job_id == job.id)))
            # keys_under lists files (local or S3), not links: a job's inputs/ are links to the uploads.
            for key, size in list(storage.keys_under(f"projects/{job.project_id}/jobs/{job.id}")):
                if key not in kept:
                    storage.delete(key)
                    report.intermediate_files += 1
                    report.intermediate_bytes += size
            job.intermediates_deleted_at = now
            report.jobs += 1
    return report


def expire_idempotency_records(sessions: sessionmaker[Session], keep_s: float, now: datetime | None = None) -> int:
    """Delete the ``Idempotency-Key`` answers stored more than ``keep_s`` seconds ago; returns how many.

    They are only for retries of one request, and without this the table grows with every create for ever.
    """
    cutoff = (now or utcnow()) - timedelta(seconds=keep_s)
    with transaction(sessions) as session:
        return session.execute(delete(IdempotencyRecord).where(IdempotencyRecord.created_at < cutoff)).rowcount
