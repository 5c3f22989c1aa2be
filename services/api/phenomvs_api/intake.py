"""From a received upload to stored artifacts: check every file by content, then store all or nothing.

Photos: each received file is an image (JPEG/PNG/TIFF, checked by :func:`check_image`) or a zip of
images (extracted by :func:`extract_zip`, each entry then checked the same way). A photo's group is
the folder it sits in (``upper/img_001.jpg`` → ``upper``: a multipart file name or a zip entry path),
else the form field ``group`` sent before it, else ``default``. Cloud: exactly one point-cloud file,
read in full by :func:`check_cloud`.

Every file is checked before anything is stored; then the files move from staging to their keys and
the rows are written in one transaction. On any failure the moved files are deleted and the
transaction rolled back, so a refused upload leaves nothing in the database or the storage.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from sqlalchemy import select
from sqlalchemy.orm import Session

from phenomvs.pipeline.jobs import CLOUD_SUFFIXES
from phenomvs.store.access import Conflict
from phenomvs.store.models import Artifact, Capture, Project
from phenomvs.store.retention import check_quota, human_bytes
from phenomvs.store.settings import ServiceSettings
from phenomvs.store.storage import Storage
from phenomvs.store.uploads import (
    UnsupportedMedia,
    UploadRejected,
    ZipLimits,
    check_cloud,
    check_image,
    extract_zip,
    head,
    is_zip,
)
from phenomvs_api.errors import ApiError
from phenomvs_api.streaming import Received

GROUP_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
DEFAULT_GROUP = "default"
CLOUD_MEDIA_TYPES = {"ply": "application/ply", "pcd": "application/x-pcd", "las": "application/vnd.las",
                     "laz": "application/vnd.laszip"}


@dataclass(frozen=True)
class CheckedFile:
    name: str  # artifact name: ``<group>/<file>`` for photos, the file name for a cloud
    path: Path  # staged file
    media_type: str
    kind: str  # photo | cloud


def _group(name: str, fallback: str | None) -> tuple[str, str]:
    """(group, file name) for a staged file's client name."""
    pure = PurePosixPath(name)
    group = pure.parent.name if len(pure.parts) > 1 else (fallback or DEFAULT_GROUP)
    if not GROUP_PATTERN.match(group):
        raise UploadRejected(f"{name}: image group {group!r} must be 1-32 letters, digits, '_' or '-'", "bad_group")
    return group, pure.name


def check_photos(received: Received, staging: Path, settings: ServiceSettings) -> tuple[list[CheckedFile], list[str]]:
    """Check every received file as an image or a zip of images; returns the photos and the skipped junk."""
    limits = ZipLimits(max_entries=settings.max_zip_entries, max_total_bytes=settings.max_upload_bytes,
                       max_ratio=settings.max_zip_ratio)
    photos: list[CheckedFile] = []
    skipped: list[str] = []
    fallback = received.fields.get("group")
    for n, file in enumerate(received.files):
        if file.size == 0:
            raise UploadRejected(f"{file.name}: the file is empty", "empty_file")
        if is_zip(head(file.path)):
            folder = staging / f"zip{n:05d}"
            entries = extract_zip(file.path, folder, limits, archive_name=file.name, skipped=skipped)
            file.path.unlink()  # the archive itself is not kept
            archive_group = file.group or fallback
            for entry in entries:
                entry_name = f"{file.name}:{entry.name}"
                info = check_image(entry.path, entry_name, settings.max_image_pixels)
                group, base = _group(entry.name, archive_group)
                photos.append(CheckedFile(f"{group}/{base}", entry.path, info.media_type, "photo"))
            continue
        info = check_image(file.path, file.name, settings.max_image_pixels)
        group, base = _group(file.name, file.group or fallback)
        photos.append(CheckedFile(f"{group}/{base}", file.path, info.media_type, "photo"))
    if not photos:
        raise UploadRejected("the upload holds no images: send JPEG, PNG or TIFF files, or a zip of them",
                             "no_images")
    names = [p.name.lower() for p in photos]
    if len(set(names)) != len(names):
        twice = sorted({p.name for p in photos if names.count(p.name.lower()) > 1})
        raise UploadRejected(f"the same file name twice in one upload: {', '.join(twice[:5])}", "duplicate_name")
    return photos, skipped


def check_cloud_upload(received: Received) -> CheckedFile:
    """The one point-cloud file of a cloud upload, read and checked."""
    if len(received.files) != 1:
        raise UploadRejected(f"a cloud upload takes exactly one file, got {len(received.files)}", "one_cloud")
    file = received.files[0]
    if file.size == 0:
        raise UploadRejected(f"{file.name}: the file is empty", "empty_file")
    suffix = PurePosixPath(file.name).suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise UnsupportedMedia(f"{file.name}: not a point-cloud file name; use one of {', '.join(CLOUD_SUFFIXES)}")
    named = file.path.with_name(f"cloud{suffix}")  # the readers choose the format by suffix
    file.path.rename(named)
    check_cloud(named, PurePosixPath(file.name).name)
    media_type = CLOUD_MEDIA_TYPES.get(suffix.lstrip("."), "text/plain")
    return CheckedFile(PurePosixPath(file.name).name, named, media_type, "cloud")


def upload_key(capture: Capture, file: CheckedFile) -> str:
    folder = "photos" if file.kind == "photo" else "cloud"
    return f"projects/{capture.project_id}/captures/{capture.id}/{folder}/{file.name}"


def store(db: Session, storage: Storage, capture: Capture, files: list[CheckedFile],
          max_images: int | None = None) -> list[Artifact]:
    """Move checked files in and add their rows (not committed); on failure, delete what moved."""
    # Names taken among the capture's own uploads (photos, its cloud); a reference cloud is apart.
    existing = set(db.scalars(select(Artifact.name).where(Artifact.capture_id == capture.id,
                                                           Artifact.kind.in_(("photo", "cloud")),
                                                           Artifact.job_id.is_(None))))
    taken = sorted(f.name for f in files if f.name in existing)
    if taken:
        raise Conflict(f"capture {capture.id} already has {', '.join(taken[:5])}"
                       f"{' and more' if len(taken) > 5 else ''}; rename the files or make a new capture")
    if max_images is not None and len(existing) + len(files) > max_images:
        raise UploadRejected(f"a capture holds at most {max_images} photos; this upload would make "
                             f"{len(existing) + len(files)}", "too_many_files")
    project = db.get(Project, capture.project_id)
    check_quota(db, project, sum(f.path.stat().st_size for f in files))
    moved: list[str] = []
    try:
        rows = []
        for file in files:
            key = upload_key(capture, file)
            stored = storage.move_in(key, file.path)
            moved.append(key)
            rows.append(Artifact(project_id=capture.project_id, capture_id=capture.id, job_id=None, stage=None,
                                 kind=file.kind, name=file.name, path=key, media_type=file.media_type,
                                 size=stored.size, sha256=stored.sha256))
        db.add_all(rows)
        if files and files[0].kind == "photo":
            groups = dict(capture.groups or {})
            for file in files:
                group = file.name.split("/", 1)[0]
                groups[group] = groups.get(group, 0) + 1
            capture.groups = groups
        db.flush()
        return rows
    except BaseException:
        for key in moved:
            storage.delete(key)
        raise


def unstore(storage: Storage, rows: list[Artifact]) -> None:
    """Delete the files of rows whose transaction did not commit."""
    for row in rows:
        storage.delete(row.path)


def ensure_disk_space(folder: Path, incoming_bytes: int) -> None:
    """Refuse with 507 before receiving ``incoming_bytes`` that the disk holding ``folder`` has no room for."""
    folder = Path(folder)
    while not folder.exists() and folder != folder.parent:  # not made yet: the disk it will be on
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    if incoming_bytes > free:
        raise ApiError(507, "insufficient_storage", f"the server's storage has {human_bytes(free)} free and this "
                       f"upload needs {human_bytes(incoming_bytes)}; nothing was stored; try again later or tell "
                       "the administrator", headers={"Retry-After": "60"})


def commit_or_unstore(db: Session, storage: Storage, rows: list[Artifact]) -> None:
    """Commit the stored rows; if the commit fails, roll back and delete their files (all or nothing)."""
    try:
        db.commit()
    except BaseException:
        db.rollback()
        unstore(storage, rows)
        raise
