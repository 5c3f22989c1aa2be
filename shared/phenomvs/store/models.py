"""The service's data model (SQLAlchemy 2 ORM), shared by the API and the workers.

Every table has an integer primary key; objects are addressed in the API by that id inside their
project (``/projects/{project_id}/plants/{plant_id}``), and a key of another project gets 404.
Times are timezone-aware UTC. The schema is created by the Alembic migrations in ``migrations/``,
never by ``create_all`` outside tests.
"""

from __future__ import annotations

import enum
from datetime import datetime, timezone

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    type_annotation_map = {dict: JSON, list: JSON, datetime: DateTime(timezone=True)}


class Role(str, enum.Enum):
    """A user's role in one project: viewers read, members upload and run jobs, admins manage."""

    viewer = "viewer"
    member = "member"
    admin = "admin"


class CaptureKind(str, enum.Enum):
    plant = "plant"
    fruit = "fruit"


class CaptureSource(str, enum.Enum):
    """What was uploaded: a photo set (reconstructed first) or a finished point cloud (traits only)."""

    photos = "photos"
    cloud = "cloud"


class JobState(str, enum.Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    canceled = "canceled"

    @property
    def finished(self) -> bool:
        return self in (JobState.succeeded, JobState.failed, JobState.canceled)


def _enum(cls: type[enum.Enum]) -> Enum:
    # Stored as plain strings (no native ENUM type), so a new state needs no ALTER TYPE on Postgres.
    return Enum(cls, native_enum=False, length=16, validate_strings=True)


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(120), unique=True)
    email: Mapped[str | None] = mapped_column(String(254))
    is_superuser: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    api_keys: Mapped[list[ApiKey]] = relationship(back_populates="user")
    memberships: Mapped[list[Membership]] = relationship(back_populates="user")


class ApiKey(Base):
    """An API key: only its hash is stored; ``prefix`` (the key's first characters) finds the row."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(120))
    prefix: Mapped[str] = mapped_column(String(16), unique=True)
    key_hash: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_used_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]

    user: Mapped[User] = relationship(back_populates="api_keys")


class Project(Base):
    """An experiment, e.g. one greenhouse season; ``layout`` holds the greenhouse (rows, spacing, landmarks)."""

    __tablename__ = "projects"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str | None] = mapped_column(Text)
    layout: Mapped[dict | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: Bytes the project's stored files (uploads and job outputs) may take; None: no quota. Set by a superuser.
    quota_bytes: Mapped[int | None] = mapped_column(BigInteger)
    #: Days a capture's photos are kept after a job reconstructed it successfully; None: kept for ever.
    photo_retention_days: Mapped[int | None]
    #: Days a succeeded job's intermediate files (what no artifact names: depth maps, features, sparse
    #: models) are kept; None: kept for ever. Results and traits are always kept.
    intermediate_retention_days: Mapped[int | None]

    memberships: Mapped[list[Membership]] = relationship(back_populates="project", cascade="all, delete-orphan")
    plants: Mapped[list[Plant]] = relationship(back_populates="project", cascade="all, delete-orphan")


class Membership(Base):
    __tablename__ = "memberships"
    __table_args__ = (UniqueConstraint("user_id", "project_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    role: Mapped[Role] = mapped_column(_enum(Role))

    user: Mapped[User] = relationship(back_populates="memberships")
    project: Mapped[Project] = relationship(back_populates="memberships")


class Plant(Base):
    """One plant followed through its life, e.g. code ``"10-53"`` at row 10, column 53."""

    __tablename__ = "plants"
    __table_args__ = (UniqueConstraint("project_id", "code"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    code: Mapped[str] = mapped_column(String(64))
    row: Mapped[int | None]
    column: Mapped[int | None]
    species: Mapped[str | None] = mapped_column(String(120))
    cultivar: Mapped[str | None] = mapped_column(String(120))
    metadata_: Mapped[dict | None] = mapped_column("metadata")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    project: Mapped[Project] = relationship(back_populates="plants")
    captures: Mapped[list[Capture]] = relationship(back_populates="plant", cascade="all, delete-orphan")


class Capture(Base):
    """One photo set or uploaded point cloud of one plant (or fruit) at one time.

    ``groups`` names the image groups and their photo counts, e.g. ``{"upper": 52, "lower": 48}``;
    the files themselves are artifacts of kind ``photo`` / ``cloud`` under the capture.
    """

    __tablename__ = "captures"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    plant_id: Mapped[int] = mapped_column(ForeignKey("plants.id", ondelete="CASCADE"), index=True)
    captured_at: Mapped[datetime]
    kind: Mapped[CaptureKind] = mapped_column(_enum(CaptureKind), default=CaptureKind.plant)
    source: Mapped[CaptureSource] = mapped_column(_enum(CaptureSource))
    groups: Mapped[dict | None]
    notes: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: When the project's retention policy deleted the photos (the reconstruction's results stay).
    photos_deleted_at: Mapped[datetime | None]

    plant: Mapped[Plant] = relationship(back_populates="captures")


class Job(Base):
    """A run of pipeline stages on one capture.

    ``stages`` is the ordered list of stage names; ``stage_progress`` maps each to 0..100 and
    ``stage_seconds`` to its run time; ``progress`` (overall percent) never decreases within a run;
    ``queue`` is the Celery queue of the current stage (``reconstruct`` or ``traits``). ``error`` is ``{"code", "message", "hint"}``
    for a person to act on; ``log`` keeps the last structured log entries.
    """

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_state_created", "state", "created_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"), index=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    state: Mapped[JobState] = mapped_column(_enum(JobState), default=JobState.queued)
    stages: Mapped[list]
    options: Mapped[dict] = mapped_column(default=dict)
    current_stage: Mapped[str | None] = mapped_column(String(32))
    stage_progress: Mapped[dict] = mapped_column(default=dict)
    stage_seconds: Mapped[dict] = mapped_column(default=dict)
    queue: Mapped[str] = mapped_column(String(32), default="traits")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    # Workers the running stage has lost (taken over after a stale heartbeat); 0 again when a stage completes
    # or the job is restarted. Capped by ServiceSettings.max_stage_kills.
    stage_kills: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    # The worker running the current stage and its last sign of life: a new worker takes over a
    # job whose heartbeat is stale (its worker was killed), and leaves alone one that is fresh.
    worker: Mapped[str | None] = mapped_column(String(255))
    heartbeat_at: Mapped[datetime | None]
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    error: Mapped[dict | None]
    log: Mapped[list] = mapped_column(default=list)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    #: When the retention policy deleted the job's intermediate files.
    intermediates_deleted_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    capture: Mapped[Capture] = relationship()


class Artifact(Base):
    """A stored file: an uploaded photo or cloud (``job_id`` null) or a stage's output.

    ``path`` is the storage key, relative to the storage root; the file is written under a
    temporary name and renamed when complete, so a row never points at half a file.
    """

    __tablename__ = "artifacts"
    __table_args__ = (UniqueConstraint("capture_id", "job_id", "name"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"), index=True)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    stage: Mapped[str | None] = mapped_column(String(32))
    kind: Mapped[str] = mapped_column(String(32))
    name: Mapped[str] = mapped_column(String(255))
    path: Mapped[str] = mapped_column(String(1024))
    media_type: Mapped[str] = mapped_column(String(100))
    size: Mapped[int] = mapped_column(BigInteger)  # bytes: a photo set's zip or a cloud may pass 2 GiB
    sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Observation(Base):
    """One measured value of one trait of one plant at one capture time (the growth time series).

    List traits (``internode_lengths``) and per-leaf values (``leaves.length``) are stored one row
    per element, with ``element`` their index; a scalar trait has ``element = 0`` (never NULL: SQL
    treats NULLs as distinct, which would defeat the unique constraint). A rerun of a job replaces
    the observations of its capture, so there is never more than one row per (capture, trait, element).
    """

    __tablename__ = "observations"
    __table_args__ = (
        UniqueConstraint("capture_id", "trait", "element", name="uq_observation_capture_trait_element"),
        Index("ix_observations_plant_trait_time", "plant_id", "trait", "captured_at"),
        # A project's series of one trait (a dashboard's query): read in the order it is served.
        Index("ix_observations_project_trait_series", "project_id", "trait", "plant_id", "element", "captured_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    plant_id: Mapped[int] = mapped_column(ForeignKey("plants.id", ondelete="CASCADE"))
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    captured_at: Mapped[datetime]
    trait: Mapped[str] = mapped_column(String(64))
    element: Mapped[int] = mapped_column(Integer, default=0)
    value: Mapped[float]
    unit: Mapped[str] = mapped_column(String(16))


class IdempotencyRecord(Base):
    """The first response to a create request carrying an ``Idempotency-Key``, replayed on retries."""

    __tablename__ = "idempotency_records"
    __table_args__ = (UniqueConstraint("user_id", "key"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(255))
    request_hash: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int]
    response: Mapped[dict]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
