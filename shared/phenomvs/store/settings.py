"""Service settings from the environment, with embedded defaults for one machine.

Without any variable set, everything lives under ``PHENOMVS_STATE_DIR`` (default ``./var``):
an SQLite database, a broker on SQLite (kombu's SQLAlchemy transport, no server needed) and the
artifact storage directory. ``DATABASE_URL`` and ``BROKER_URL`` switch the same code to Postgres and
Redis; ``STORAGE_URL=s3://bucket/prefix`` (with ``S3_ENDPOINT_URL`` for MinIO and the like) moves the
artifacts to an S3-compatible store (docs/storage.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from phenomvs.store.cache import DEFAULT_CACHE_BYTES

MiB = 1024 * 1024


def _int(name: str, default: int, minimum: int | None = None) -> int:
    text = os.environ.get(name)
    if text is None or text == "":
        return default
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name} must be a whole number, got {text!r}") from None
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be {minimum} or more, got {text!r}")
    return value


def _float(name: str, default: float) -> float:
    text = os.environ.get(name, "").strip()
    if text == "":
        return default
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{name} must be a number of seconds, got {text!r}") from None
    if not value >= 0:
        raise ValueError(f"{name} must be zero or more, got {text!r}")
    return value


def _flag(name: str, default: bool) -> bool:
    text = os.environ.get(name, "").strip().lower()
    if text == "":
        return default
    if text in {"1", "true", "yes", "on"}:
        return True
    if text in {"0", "false", "no", "off"}:
        return False
    raise ValueError(f"{name} must be 1/true/yes/on or 0/false/no/off, got {text!r}")


@dataclass(frozen=True)
class ServiceSettings:
    state_dir: Path
    database_url: str
    broker_url: str
    storage_dir: Path
    #: Largest request body accepted, checked while it streams (bytes).
    max_upload_bytes: int = 4096 * MiB
    #: Largest image accepted, in pixels (width × height), read from the header before decoding.
    max_image_pixels: int = 80_000_000
    max_images: int = 2000
    max_zip_entries: int = 5000
    max_zip_ratio: int = 200
    #: Longest a job may run; the broker's visibility timeout is set above it.
    job_time_limit_s: int = 6 * 3600
    api_url: str = "http://127.0.0.1:8000"
    #: Where artifacts are kept: unset or ``file://`` for ``storage_dir``, ``s3://bucket/prefix`` for S3.
    storage_url: str | None = None
    #: The S3 API's URL for a store other than AWS (MinIO, Ceph, moto); None for AWS itself.
    s3_endpoint_url: str | None = None
    #: Bytes of downloaded inputs a machine keeps for reuse on S3 storage (least recently used out first).
    input_cache_bytes: int = DEFAULT_CACHE_BYTES
    #: Downloads from S3: True answers 307 to a presigned URL, False streams the object through the API.
    s3_redirect_downloads: bool = True
    #: How long a presigned download URL stays valid (seconds).
    s3_presign_s: int = 300
    #: Webhooks may go to this machine and private networks (a lab's own receivers); else public hosts only.
    webhook_allow_private: bool = False
    #: Seconds a running stage may go without a heartbeat before another worker takes it over
    #: (phenomvs.store.jobs.STALE_AFTER_S; the heartbeat comes every few seconds).
    stale_after_s: float = 20.0
    #: Seconds a queued job may sit on an empty queue before its message counts as lost and is sent again.
    queued_grace_s: float = 60.0
    #: Seconds between a worker's sweeps for such orphaned jobs.
    sweep_interval_s: float = 30.0
    #: Workers a stage may lose (killed by the hard time limit, the OOM killer, a crash) before the job fails
    #: rather than going to yet another worker (phenomvs.store.jobs.MAX_STAGE_KILLS).
    max_stage_kills: int = 3
    #: Seconds an uncommitted chunked upload may stay idle before it is swept.
    upload_stale_s: float = 24 * 3600.0
    #: Seconds a create's ``Idempotency-Key`` answer is kept for retries (a day, as most APIs keep them); an older
    #: key counts as new, and the API's hourly sweep deletes its record.
    idempotency_keep_s: float = 24 * 3600.0
    #: Seconds between two passes of the API's webhook dispatcher (0: no dispatcher in this process).
    webhook_poll_s: float = 2.0
    #: ``/metrics`` without an API key, for a Prometheus scraper on an internal network; by default it needs one.
    metrics_public: bool = False

    @classmethod
    def from_env(cls) -> ServiceSettings:
        state = Path(os.environ.get("PHENOMVS_STATE_DIR", "var")).resolve()
        return cls(
            state_dir=state,
            database_url=os.environ.get("DATABASE_URL") or f"sqlite:///{state / 'phenomvs.db'}",
            broker_url=os.environ.get("BROKER_URL") or f"sqla+sqlite:///{state / 'broker.db'}",
            storage_dir=Path(os.environ.get("STORAGE_DIR") or state / "storage").resolve(),
            max_upload_bytes=_int("PHENOMVS_MAX_UPLOAD_BYTES", cls.max_upload_bytes),
            max_image_pixels=_int("PHENOMVS_MAX_IMAGE_PIXELS", cls.max_image_pixels),
            max_images=_int("PHENOMVS_MAX_IMAGES", cls.max_images),
            max_zip_entries=_int("PHENOMVS_MAX_ZIP_ENTRIES", cls.max_zip_entries),
            max_zip_ratio=_int("PHENOMVS_MAX_ZIP_RATIO", cls.max_zip_ratio),
            job_time_limit_s=_int("PHENOMVS_JOB_TIME_LIMIT_S", cls.job_time_limit_s),
            api_url=os.environ.get("PHENOMVS_API_URL", cls.api_url),
            storage_url=os.environ.get("STORAGE_URL") or None,
            s3_endpoint_url=os.environ.get("S3_ENDPOINT_URL") or None,
            input_cache_bytes=_int("PHENOMVS_INPUT_CACHE_BYTES", cls.input_cache_bytes),
            s3_redirect_downloads=_flag("S3_REDIRECT_DOWNLOADS", cls.s3_redirect_downloads),
            s3_presign_s=_int("S3_PRESIGN_S", cls.s3_presign_s),
            webhook_allow_private=_flag("PHENOMVS_WEBHOOK_ALLOW_PRIVATE", cls.webhook_allow_private),
            stale_after_s=_float("PHENOMVS_STALE_AFTER_S", cls.stale_after_s),
            queued_grace_s=_float("PHENOMVS_QUEUED_GRACE_S", cls.queued_grace_s),
            sweep_interval_s=_float("PHENOMVS_SWEEP_INTERVAL_S", cls.sweep_interval_s),
            max_stage_kills=_int("PHENOMVS_MAX_STAGE_KILLS", cls.max_stage_kills, minimum=1),
            upload_stale_s=_float("PHENOMVS_UPLOAD_STALE_S", cls.upload_stale_s),
            idempotency_keep_s=_float("PHENOMVS_IDEMPOTENCY_KEEP_S", cls.idempotency_keep_s),
            webhook_poll_s=_float("PHENOMVS_WEBHOOK_POLL_S", cls.webhook_poll_s),
            metrics_public=_flag("PHENOMVS_METRICS_PUBLIC", cls.metrics_public),
        )
