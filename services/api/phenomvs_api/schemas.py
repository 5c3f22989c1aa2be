"""Request and response bodies of the API (pydantic 2). Times are ISO 8601 in UTC (a time without an
offset is taken as UTC); lengths in metres as in TRAITS.md."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from phenomvs.store.models import CaptureKind, CaptureSource, JobState, Role
from phenomvs.store.times import as_utc

T = TypeVar("T")
Utc = Annotated[datetime, AfterValidator(as_utc)]
Name = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]+$")]
Metadata = Annotated[dict[str, Any], Field(description="free key-value metadata (JSON object, at most 16 kB)")]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class Page(BaseModel, Generic[T]):
    """One page of a list; pass ``next_cursor`` as ``cursor`` for the next (null: this was the last)."""

    items: list[T]
    next_cursor: str | None = None


# ----------------------------------------------------------------- users and keys

class UserOut(_Out):
    id: int
    name: str
    email: str | None
    is_superuser: bool
    created_at: Utc


class UserCreate(_In):
    name: Annotated[str, Field(min_length=1, max_length=120, pattern=r"^[A-Za-z0-9_.@-]+$")]
    email: Annotated[str | None, Field(max_length=254)] = None
    is_superuser: bool = False


class KeyCreate(_In):
    name: Annotated[str, Field(min_length=1, max_length=120)] = "default"


class KeyOut(_Out):
    id: int
    name: str
    prefix: str
    created_at: Utc
    last_used_at: Utc | None
    revoked_at: Utc | None


class KeyCreated(KeyOut):
    key: str = Field(description="the whole key, shown this once: it cannot be read back")


class Me(BaseModel):
    user: UserOut
    key: KeyOut
    projects: list[MembershipOut]


# ----------------------------------------------------------------- projects and members

class ProjectCreate(_In):
    name: Name
    description: Annotated[str | None, Field(max_length=10_000)] = None
    layout: dict[str, Any] | None = Field(None, description="greenhouse layout: rows, spacing, landmarks")


RetentionDays = Annotated[int | None, Field(ge=0, le=36_500)]


class ProjectUpdate(_In):
    name: Name | None = None
    description: Annotated[str | None, Field(max_length=10_000)] = None
    layout: dict[str, Any] | None = None
    photo_retention_days: RetentionDays = Field(None, description="days a capture's photos are kept after a job "
                                                "reconstructed it successfully (null: for ever)")
    intermediate_retention_days: RetentionDays = Field(None, description="days a succeeded job's intermediate "
                                                       "files are kept (null: for ever); results are always kept")


class QuotaSet(_In):
    quota_bytes: Annotated[int | None, Field(ge=0, le=2**62)] = Field(
        description="bytes the project's files may take (null: no quota)")


class UsageKind(_Out):
    bytes: int
    files: int


class StorageOut(_Out):
    """A project's stored files against its quota, and its retention policy."""

    bytes: int = Field(description="bytes of the project's artifacts (uploads and job outputs)")
    files: int
    by_kind: dict[str, UsageKind]
    quota_bytes: int | None
    photo_retention_days: int | None
    intermediate_retention_days: int | None


class ProjectOut(_Out):
    id: int
    name: str
    description: str | None
    layout: dict[str, Any] | None
    created_at: Utc
    role: Role | None = Field(None, description="your role in the project")
    quota_bytes: int | None = None
    photo_retention_days: int | None = None
    intermediate_retention_days: int | None = None


class MemberSet(_In):
    role: Role


class MembershipOut(BaseModel):
    project_id: int
    user_id: int
    user_name: str
    role: Role


# ----------------------------------------------------------------- plants and captures

class PlantCreate(_In):
    code: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f/]+$",
                               examples=["10-53"])]
    row: int | None = None
    column: int | None = None
    species: Annotated[str | None, Field(max_length=120)] = None
    cultivar: Annotated[str | None, Field(max_length=120)] = None
    metadata: Metadata | None = None


class PlantUpdate(_In):
    code: Annotated[str | None, Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f/]+$")] = None
    row: int | None = None
    column: int | None = None
    species: Annotated[str | None, Field(max_length=120)] = None
    cultivar: Annotated[str | None, Field(max_length=120)] = None
    metadata: Metadata | None = None


class PlantOut(_Out):
    id: int
    project_id: int
    code: str
    row: int | None
    column: int | None
    species: str | None
    cultivar: str | None
    metadata: dict[str, Any] | None = Field(None, validation_alias="metadata_")
    created_at: Utc


class CaptureCreate(_In):
    plant_id: int
    captured_at: Utc = Field(description="when the photos were taken (UTC; no offset = UTC)")
    kind: CaptureKind = CaptureKind.plant
    source: CaptureSource = Field(description="photos (reconstructed first) or cloud (traits only)")
    notes: Annotated[str | None, Field(max_length=10_000)] = None


class CaptureOut(_Out):
    id: int
    project_id: int
    plant_id: int
    captured_at: Utc
    kind: CaptureKind
    source: CaptureSource
    groups: dict[str, int] | None = Field(None, description="image groups and their photo counts")
    notes: str | None
    created_at: Utc


class ArtifactOut(_Out):
    id: int
    project_id: int
    capture_id: int
    job_id: int | None
    stage: str | None
    kind: str
    name: str
    media_type: str
    size: int
    sha256: str
    created_at: Utc
    url: str = Field("", description="where to download it (supports Range and If-None-Match)")


class UploadOut(BaseModel):
    capture: CaptureOut
    added: list[ArtifactOut]
    skipped: list[str] = Field(default_factory=list, description="archive junk left out (__MACOSX, .DS_Store)")


# ----------------------------------------------------------------- jobs

class JobCreate(_In):
    capture_id: int
    stages: list[str] | None = Field(None, description="stage names in order; default from the capture's source")
    options: dict[str, Any] | None = Field(None, description="job options; schema at GET /api/v1/options")


class Rerun(_In):
    from_stage: str = Field(description="the first stage to run again; earlier stages' outputs are reused")


class StageOut(BaseModel):
    name: str
    queue: str
    percent: float
    seconds: float | None


class JobOut(BaseModel):
    id: int
    project_id: int
    capture_id: int
    state: JobState
    stages: list[StageOut]
    current_stage: str | None
    percent: float = Field(description="overall percent, 0..100, never decreasing within a run")
    queue: str
    queue_position: int | None = Field(None, description="queued jobs ahead of this one in its queue")
    options: dict[str, Any]
    attempts: int
    cancel_requested: bool
    error: dict[str, Any] | None = Field(None, description="{code, message, hint} when the job failed")
    log: list[dict[str, Any]] = Field(default_factory=list, description="the last structured log entries")
    created_by: int | None
    created_at: Utc
    started_at: Utc | None
    finished_at: Utc | None
    updated_at: Utc


class OptionsOut(BaseModel):
    stages: list[str]
    schema_: dict[str, Any] = Field(alias="schema", serialization_alias="schema")


# ----------------------------------------------------------------- series

class SeriesPoint(BaseModel):
    captured_at: Utc
    value: float
    capture_id: int
    job_id: int | None


class Series(BaseModel):
    plant_id: int
    plant_code: str
    trait: str
    element: int = Field(description="index in a list trait (internode_lengths), 0 for a scalar")
    unit: str
    points: list[SeriesPoint]


class SeriesOut(BaseModel):
    project_id: int
    series: list[Series]


# ----------------------------------------------------------------- service

class Check(BaseModel):
    ok: bool
    detail: str | None = None


class Ready(BaseModel):
    ok: bool
    checks: dict[str, Check]


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str


Me.model_rebuild()
