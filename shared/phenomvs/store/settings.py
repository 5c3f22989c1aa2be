"""Service settings from the environment, with embedded defaults for one machine.

Without any variable set, everything lives under ``PHENOMVS_STATE_DIR`` (default ``./var``):
an SQLite database, a broker on SQLite (kombu's SQLAlchemy transport, no server needed) and the
artifact storage directory. ``DATABASE_URL`` and ``BROKER_URL`` switch the same code to Postgres and
Redis.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

MiB = 1024 * 1024


def _int(name: str, default: int) -> int:
    text = os.environ.get(name)
    if text is None or text == "":
        return default
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{name} must be a whole number, got {text!r}") from None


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
        )
