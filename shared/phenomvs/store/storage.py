"""Artifact storage on a local directory, and :func:`open_storage`, which picks it or S3 from the settings.

Keys are relative POSIX paths (``projects/3/captures/12/photos/upper/img_001.jpg``). A file is
written under a temporary name beside its final one and renamed when complete, so a reader never
sees half a file and a rerun that dies midway leaves nothing under the final name.

Keys under ``tmp/`` (:data:`STAGING_PREFIX`) are staging: uploads being received and checked. They are on
the local disk with either storage; see :mod:`phenomvs.store.s3` and docs/storage.md.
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
from typing import TYPE_CHECKING, BinaryIO, Union

from phenomvs.errors import PhenoMVSError

if TYPE_CHECKING:
    from phenomvs.store.s3 import S3Storage
    from phenomvs.store.settings import ServiceSettings

#: Keys of staging (uploads not yet checked): always on the local disk, never in an object store.
STAGING_PREFIX = "tmp/"


def is_staging_key(key: str) -> bool:
    return key.startswith(STAGING_PREFIX)


class StorageError(PhenoMVSError):
    """The storage cannot be used: missing bucket, refused credentials, unreachable endpoint."""

    code = "storage_unavailable"


@dataclass(frozen=True)
class StoredFile:
    key: str
    size: int
    sha256: str


def write_chunks(storage, key: str, chunks, max_bytes: int | None = None) -> StoredFile:
    """Write byte chunks through ``storage.open_write(key)`` (which keeps nothing if this raises), with their
    size and SHA-256; past ``max_bytes`` it raises."""
    digest, size = hashlib.sha256(), 0
    with storage.open_write(key) as handle:
        for chunk in chunks:
            size += len(chunk)
            if max_bytes is not None and size > max_bytes:
                raise PhenoMVSError(f"{PurePosixPath(key).name}: larger than the limit of {max_bytes} bytes")
            digest.update(chunk)
            handle.write(chunk)
    return StoredFile(key, size, digest.hexdigest())


class LocalStorage:
    """Every object is a file under ``root``; a job works in its own folder there, so nothing is copied."""

    is_remote = False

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
        return write_chunks(self, key, chunks, max_bytes)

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

    def problem(self) -> str | None:
        """Why the storage root is not writable (one line), None when it is (for ``/readyz``)."""
        probe = self.root / f".probe-{uuid.uuid4().hex}"
        try:
            probe.write_bytes(b"ok")
            probe.unlink()
            return None
        except OSError as exc:
            return f"the storage folder {self.root} is not writable ({exc.strerror or exc})"

    def ok(self) -> bool:
        return self.problem() is None

    # Reading, for code that serves both storages (downloads, workers).

    def open_range(self, key: str, start: int = 0, length: int | None = None) -> Iterator[bytes]:
        """The bytes of ``key`` from ``start``, ``length`` of them (all to the end when None), in chunks."""
        with open(self.path(key), "rb") as handle:
            handle.seek(start)
            left = length
            while left is None or left > 0:
                chunk = handle.read(1 << 20 if left is None else min(1 << 20, left))
                if not chunk:
                    break
                if left is not None:
                    left -= len(chunk)
                yield chunk

    def read_bytes(self, key: str) -> bytes:
        return self.path(key).read_bytes()

    def keys_under(self, prefix: str) -> Iterator[tuple[str, int]]:
        """``(key, size in bytes)`` of every file under the folder key ``prefix`` (links, such as a job's
        ``inputs/``, are not objects of their own and are left out)."""
        folder = self.path(prefix)
        if folder.is_dir():
            for file in sorted(folder.rglob("*")):
                if file.is_file() and not file.is_symlink():
                    yield file.relative_to(self.root).as_posix(), file.stat().st_size

    def fetch(self, key: str, destination: Path) -> Path:
        """Copy ``key`` to the local file ``destination``."""
        destination = Path(destination)
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.path(key), destination)
        return destination

    def local_path(self, key: str, cache_dir: Path | None = None) -> Path:
        """A local file with the content of ``key``: the file itself (``cache_dir`` is for remote storage)."""
        path = self.path(key)
        if not path.is_file():
            raise FileNotFoundError(key)
        return path

    def presigned_url(self, key: str, seconds: int, filename: str | None = None,
                      media_type: str | None = None) -> str | None:
        """None: a local file has no URL of its own; the API streams it."""
        return None

    # Job working directories: a worker builds its outputs in place, so they are stored as they are made.

    def work_dir(self, prefix: str) -> Path:
        """The job's folder in the storage itself (it holds the outputs of its earlier stages)."""
        folder = self.path(prefix)
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def materialize(self, prefix: str, folder: Path) -> int:
        """Nothing to do: :meth:`work_dir` already holds the stored objects."""
        return 0

    def publish(self, prefix: str, folder: Path) -> int:
        """Nothing to do: ``folder`` is where the objects of ``prefix`` are stored."""
        return 0

    def release_work(self, folder: Path) -> None:
        """Nothing to do: the work folder is the stored one."""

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


Storage = Union[LocalStorage, "S3Storage"]


def open_storage(settings: ServiceSettings) -> Storage:
    """The storage named by ``settings.storage_url``: unset or ``file://`` -> :class:`LocalStorage` on
    ``storage_dir``; ``s3://bucket/prefix`` -> :class:`~phenomvs.store.s3.S3Storage` on
    ``s3_endpoint_url`` (AWS when unset), with staging and workdirs in ``storage_dir`` on this machine."""
    url = (settings.storage_url or "").strip()
    if not url or url.startswith("file://"):
        root = Path(url[len("file://"):]) if url.startswith("file://") and len(url) > len("file://") else None
        return LocalStorage(root or settings.storage_dir)
    if url.startswith("s3://"):
        from phenomvs.store.s3 import S3Storage, parse_s3_url

        bucket, prefix = parse_s3_url(url)
        return S3Storage(bucket, prefix, local_root=settings.storage_dir, endpoint_url=settings.s3_endpoint_url,
                         cache_bytes=settings.input_cache_bytes)
    raise PhenoMVSError(f"STORAGE_URL {url!r}: use s3://bucket/prefix or file:///a/folder (or leave it unset)")
