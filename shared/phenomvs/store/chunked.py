"""Resumable chunked uploads: the part arithmetic, assembling the parts of a file, and the sweep of stale uploads.

A file of ``size`` bytes is cut into ``ceil(size / part_size)`` parts numbered from 1; every part but the last
is ``part_size`` bytes. Part ``n`` of file ``i`` is stored at ``<staging_key>/<i>/<n>.part``, a staging key:
on this machine's disk with either storage (local folder or S3).
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timedelta, timezone
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from phenomvs.store.storage import Storage
from phenomvs.store.times import as_utc
from phenomvs.store.upload_models import ChunkedUpload, UploadState


def part_count(size: int, part_size: int) -> int:
    """Parts of a file of ``size`` bytes (an empty file has none; the API refuses empty files)."""
    return -(-size // part_size)


def part_length(size: int, part_size: int, part_number: int) -> int:
    """Bytes of part ``part_number`` (1-based) of a file of ``size`` bytes."""
    return min(part_size, size - (part_number - 1) * part_size)


def part_key(staging_key: str, file_index: int, part_number: int) -> str:
    return f"{staging_key}/{file_index}/{part_number}.part"


def manifest_digest(files: list[tuple[str, int, str]], part_size: int) -> str:
    """SHA-256 of the declared ``(name, size, sha256)`` list and part size: the identity of an upload."""
    return hashlib.sha256(json.dumps([part_size, files], separators=(",", ":")).encode()).hexdigest()


def assemble(storage: Storage, staging_key: str, file_index: int, parts: int, target: Path) -> tuple[int, str]:
    """Concatenate the parts of one file into ``target`` (a single part is moved); returns its size and SHA-256.
    The parts are consumed: a failed check means sending them again."""
    digest, size = hashlib.sha256(), 0
    target.parent.mkdir(parents=True, exist_ok=True)
    if parts == 1:  # one part is the file already: hash it and move it, no copy
        source = storage.local_path(part_key(staging_key, file_index, 1))
        with open(source, "rb") as handle:
            while chunk := handle.read(1 << 20):
                digest.update(chunk)
                size += len(chunk)
        os.replace(source, target)
        return size, digest.hexdigest()
    with open(target, "wb") as out:
        for number in range(1, parts + 1):
            with open(storage.local_path(part_key(staging_key, file_index, number)), "rb") as handle:
                while chunk := handle.read(1 << 20):
                    digest.update(chunk)
                    size += len(chunk)
                    out.write(chunk)
    return size, digest.hexdigest()


def sweep_stale(session: Session, storage: Storage, older_than_s: float, now: datetime | None = None) -> list[int]:
    """Delete uploads not committed and idle for more than ``older_than_s`` seconds (rows and staged parts);
    also the staged parts left by committed or aborted ones. Returns the ids swept; the caller commits."""
    now = now or datetime.now(timezone.utc)
    limit = now - timedelta(seconds=older_than_s)
    swept = []
    for upload in session.scalars(select(ChunkedUpload).where(ChunkedUpload.state != UploadState.committed)):
        if as_utc(upload.updated_at) < limit:
            storage.delete_prefix(upload.staging_key)
            session.delete(upload)
            swept.append(upload.id)
    return swept
