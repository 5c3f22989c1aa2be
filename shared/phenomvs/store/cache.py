"""A size-capped folder of downloaded files, least recently used out first.

A worker on remote storage (S3) downloads a capture's photos once and reuses them for the later jobs of
the capture (:meth:`~phenomvs.store.s3.S3Storage.local_path`). Without a cap that folder grows with every
capture the machine ever processed, until the disk is full and every job fails. A file's modification
time is its last use (the reader touches it on each reuse), so the oldest go first; files used in the last
``min_idle_s`` are kept even past the cap, since a running job may be about to open them.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

#: What a machine's download cache may hold by default (``PHENOMVS_INPUT_CACHE_BYTES``): a few seasons' photo
#: sets of 100 photos (~300 MB each) without filling a worker's disk.
DEFAULT_CACHE_BYTES = 20 * 1024**3
#: Files used within this many seconds are never evicted.
MIN_IDLE_S = 600.0


@dataclass(frozen=True)
class Pruned:
    files: int
    bytes: int
    #: Bytes the folder holds afterwards (ETag sidecars not counted).
    remaining: int


def sidecar(path: Path) -> Path:
    """The ETag file kept beside a cached download (``.name.etag``), removed with it."""
    return path.with_name(f".{path.name}.etag")


def touch(path: Path) -> None:
    """Mark ``path`` as just used (its modification time is its last use)."""
    os.utime(path)


def prune(root: Path, max_bytes: int, *, keep: Path | None = None, min_idle_s: float = MIN_IDLE_S,
          now: float | None = None) -> Pruned:
    """Delete the least recently used files under ``root`` until it holds at most ``max_bytes``.

    ``keep`` (the file just fetched) and files used less than ``min_idle_s`` seconds ago stay, so the
    folder may end above the cap while they are in use. ETag sidecars go with their files and do not count.
    Files vanishing meanwhile (another process pruning) are skipped.
    """
    root = Path(root)
    now = time.time() if now is None else now
    entries = []
    for path in root.rglob("*"):
        if path.name.startswith(".") and path.name.endswith(".etag"):
            continue
        try:
            info = path.stat()
        except FileNotFoundError:
            continue
        if path.is_file():
            entries.append((info.st_mtime, info.st_size, path))
    total = sum(size for _, size, _ in entries)
    files = freed = 0
    for used, size, path in sorted(entries):
        if total - freed <= max_bytes:
            break
        if path == keep or now - used < min_idle_s:
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            continue
        sidecar(path).unlink(missing_ok=True)
        files, freed = files + 1, freed + size
    return Pruned(files, freed, total - freed)
