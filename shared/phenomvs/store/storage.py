"""Artifact storage on a local directory.

Keys are relative POSIX paths (``projects/3/captures/12/photos/upper/img_001.jpg``). A file is
written under a temporary name beside its final one and renamed when complete, so a reader never
sees half a file and a rerun that dies midway leaves nothing under the final name.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from phenomvs.errors import PhenoMVSError


@dataclass(frozen=True)
class StoredFile:
    key: str
    size: int
    sha256: str


class LocalStorage:
    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file of ``key``; refuses keys that would leave the storage root."""
        pure = PurePosixPath(key)
        if pure.is_absolute() or ".." in pure.parts or not pure.parts:
            raise PhenoMVSError(f"invalid storage key {key!r}")
        return self.root.joinpath(*pure.parts)

    @contextmanager
    def open_write(self, key: str) -> Iterator[BinaryIO]:
        """Write ``key`` atomically: the file appears under its name only if the block completes."""
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        temporary = final.with_name(f".{final.name}.{uuid.uuid4().hex}.part")
        try:
            with open(temporary, "wb") as handle:
                yield handle
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, final)
        finally:
            temporary.unlink(missing_ok=True)

    def put_stream(self, key: str, chunks, max_bytes: int | None = None) -> StoredFile:
        """Store an iterable of byte chunks under ``key``; over ``max_bytes`` nothing is kept."""
        digest, size = hashlib.sha256(), 0
        with self.open_write(key) as handle:
            for chunk in chunks:
                size += len(chunk)
                if max_bytes is not None and size > max_bytes:
                    raise PhenoMVSError(f"{PurePosixPath(key).name}: larger than the limit of {max_bytes} bytes")
                digest.update(chunk)
                handle.write(chunk)
        return StoredFile(key, size, digest.hexdigest())

    def put_file(self, key: str, source: Path) -> StoredFile:
        with open(source, "rb") as handle:
            return self.put_stream(key, iter(lambda: handle.read(1 << 20), b""))

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        return self.path(key).stat().st_size

    def delete(self, key: str) -> None:
        self.path(key).unlink(missing_ok=True)

    def delete_prefix(self, prefix: str) -> None:
        """Remove everything under ``prefix`` (a folder key), e.g. a capture whose upload failed."""
        folder = self.path(prefix)
        if folder.is_dir():
            shutil.rmtree(folder)

    def ok(self) -> bool:
        """Whether the storage root is writable (for ``/readyz``)."""
        probe = self.root / f".probe-{uuid.uuid4().hex}"
        try:
            probe.write_bytes(b"ok")
            probe.unlink()
            return True
        except OSError:
            return False

    def move_in(self, key: str, source: Path) -> StoredFile:
        """Move the local file ``source`` (on the same file system, e.g. a staging folder under the root)
        to ``key``, atomically; its SHA-256 is computed on the way. An existing ``key`` is replaced."""
        digest, size = hashlib.sha256(), 0
        with open(source, "rb") as handle:
            while chunk := handle.read(1 << 20):
                digest.update(chunk)
                size += len(chunk)
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(source, final)
        return StoredFile(key, size, digest.hexdigest())

    def staging(self) -> tuple[str, Path]:
        """A fresh, empty staging folder under the root (key and path): uploads land here until checked,
        then move in with :meth:`move_in`; ``delete_prefix(key)`` removes whatever is left."""
        key = f"tmp/uploads/{uuid.uuid4().hex}"
        folder = self.path(key)
        folder.mkdir(parents=True)
        return key, folder
