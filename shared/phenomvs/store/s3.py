"""Artifact storage on an S3-compatible object store (AWS S3, MinIO, Ceph, moto), through boto3.

Only the durable objects live in the bucket: uploaded photos and clouds, and the outputs of job stages, each
under ``<prefix>/<key>``. What is temporary or worked on stays on this machine's disk, in a
:class:`~phenomvs.store.storage.LocalStorage` at ``local_root``: upload staging (keys under ``tmp/``), job
working directories (:meth:`S3Storage.work_dir`) and a cache of downloaded inputs (:meth:`S3Storage.local_path`).
So an API on one machine and workers on others share artifacts through the bucket alone.

Every failure to reach or use the store raises :class:`StorageError` with a message that says what to fix
(bucket missing, credentials refused, endpoint unreachable).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import BinaryIO

import boto3
from boto3.exceptions import S3UploadFailedError
from boto3.s3.transfer import TransferConfig
from botocore.config import Config
from botocore.exceptions import BotoCoreError, ClientError, EndpointConnectionError, NoCredentialsError

from phenomvs.errors import PhenoMVSError
from phenomvs.store import cache
from phenomvs.store.storage import STAGING_PREFIX, LocalStorage, StorageError, StoredFile, is_staging_key, write_chunks

MiB = 1024 * 1024
#: Files above this size go up in parts of this size (boto3's multipart upload); S3 allows 10 000 parts.
MULTIPART_BYTES = 64 * MiB
#: Bytes per read when hashing a file or streaming an object.
BLOCK = 1 << 20
#: Keys per DeleteObjects request (the S3 maximum).
DELETE_BATCH = 1000

_CREDENTIAL_CODES = {"InvalidAccessKeyId", "SignatureDoesNotMatch", "AccessDenied", "403", "InvalidToken",
                     "ExpiredToken"}


class StorageUnreachable(StorageError, ConnectionError):
    """The endpoint did not answer: worth a retry (a worker releases the stage for another try)."""


def parse_s3_url(url: str) -> tuple[str, str]:
    """``s3://bucket/some/prefix`` -> ``("bucket", "some/prefix")``; the prefix may be empty."""
    if not url.startswith("s3://"):
        raise PhenoMVSError(f"STORAGE_URL {url!r} is not an s3://bucket/prefix URL")
    bucket, _, prefix = url[len("s3://"):].partition("/")
    if not bucket:
        raise PhenoMVSError(f"STORAGE_URL {url!r} names no bucket (s3://bucket/prefix)")
    return bucket, prefix.strip("/")


def _sha256_of(path: Path) -> tuple[int, str]:
    """Size (bytes) and SHA-256 of a local file."""
    digest, size = hashlib.sha256(), 0
    with open(path, "rb") as handle:
        while chunk := handle.read(BLOCK):
            digest.update(chunk)
            size += len(chunk)
    return size, digest.hexdigest()


class S3Storage:
    """Durable objects in ``s3://bucket/prefix``; staging, job workdirs and caches under ``local_root``.

    Same public methods as :class:`~phenomvs.store.storage.LocalStorage`; keys under ``tmp/`` (staging) are
    served by the local disk, every other key by the bucket.
    """

    is_remote = True

    def __init__(self, bucket: str, prefix: str = "", *, local_root: Path, endpoint_url: str | None = None,
                 client=None, multipart_bytes: int = MULTIPART_BYTES, cache_bytes: int = cache.DEFAULT_CACHE_BYTES) -> None:
        self.bucket, self.prefix, self.endpoint_url = bucket, prefix.strip("/"), endpoint_url
        #: What :meth:`local_path`'s download cache may hold on this machine (least recently used out first).
        self.cache_bytes = cache_bytes
        # Bytes each cache folder held at its last prune plus what was downloaded into it since: the folder
        # is walked again only when that may pass the cap, not after every download (another process
        # downloading into the same folder is seen at the next walk, so the folder may pass the cap by that).
        self._cache_used: dict[Path, int] = {}
        self.local = LocalStorage(local_root)
        #: This machine's side of the storage (staging, workdirs); LocalStorage.root is the whole storage.
        self.root = self.local.root
        # Credentials and region come from the usual AWS variables or files (boto3 reads them); s3v4 signs
        # presigned URLs the way every S3-compatible server accepts.
        self.client = client or boto3.client(
            "s3", endpoint_url=endpoint_url,
            config=Config(signature_version="s3v4", connect_timeout=5, read_timeout=60,
                          retries={"max_attempts": 3, "mode": "standard"}))
        # /readyz must answer within a probe's timeout: one try, short timeouts.
        self.probe_client = client or boto3.client(
            "s3", endpoint_url=endpoint_url,
            config=Config(signature_version="s3v4", connect_timeout=2, read_timeout=3, retries={"max_attempts": 1}))
        self.transfer = TransferConfig(multipart_threshold=multipart_bytes, multipart_chunksize=multipart_bytes)

    def __repr__(self) -> str:
        return f"S3Storage(s3://{self.bucket}/{self.prefix}, endpoint={self.endpoint_url or 'AWS'})"

    # ------------------------------------------------------------------ keys and errors

    def object_key(self, key: str) -> str:
        """The bucket's key of ``key`` (checked as LocalStorage checks it: relative, no ``..``)."""
        self.local.path(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def _where(self) -> str:
        return f"s3://{self.bucket}" + (f" at {self.endpoint_url}" if self.endpoint_url else "")

    def _missing_bucket(self, action: str) -> StorageError:
        return StorageError(f"cannot {action}: the bucket {self._where()} does not exist (create it, or fix "
                            "STORAGE_URL)")

    def _error(self, exc: Exception, action: str) -> StorageError:
        """A one-line, actionable error for a failed ``action`` (e.g. ``"upload projects/1/…"``)."""
        where = self._where()
        if isinstance(exc, NoCredentialsError):
            return StorageError(f"cannot {action}: no S3 credentials (set AWS_ACCESS_KEY_ID and "
                                "AWS_SECRET_ACCESS_KEY, or an AWS profile)")
        if isinstance(exc, EndpointConnectionError):
            return StorageUnreachable(f"cannot {action}: the S3 endpoint of {where} does not answer "
                                      "(check S3_ENDPOINT_URL and the network)")
        if isinstance(exc, ClientError):
            code = str(exc.response.get("Error", {}).get("Code", ""))
            if code in {"NoSuchBucket", "404"}:
                return self._missing_bucket(action)
            if code in _CREDENTIAL_CODES:
                return StorageError(f"cannot {action}: {where} refused the credentials ({code}); check "
                                    "AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY and the bucket policy")
            return StorageError(f"cannot {action}: {where} answered {code or 'an error'}")
        return StorageUnreachable(f"cannot {action} on {where}: {' '.join(str(exc).split())[:200]}")

    def _missing(self, exc: Exception, key: str, action: str) -> Exception:
        """What a failed request on ``key`` means: FileNotFoundError when the object is missing from an existing
        bucket, else the StorageError of :meth:`_error`."""
        code = exc.response.get("Error", {}).get("Code") if isinstance(exc, ClientError) else None
        if code in {"404", "NoSuchKey", "NotFound"}:
            # HEAD has no body, so a missing bucket answers 404 as a missing object does: ask the bucket.
            return FileNotFoundError(key) if self._bucket_exists() else self._missing_bucket(f"{action} {key}")
        return self._error(exc, f"{action} {key}")

    def _head(self, key: str) -> dict | None:
        """The object's metadata, None when there is no such object (in an existing bucket)."""
        try:
            return self.client.head_object(Bucket=self.bucket, Key=self.object_key(key))
        except (ClientError, BotoCoreError) as exc:
            error = self._missing(exc, key, "read")
            if isinstance(error, FileNotFoundError):
                return None
            raise error from exc

    def _bucket_exists(self, client=None) -> bool:
        try:
            (client or self.client).head_bucket(Bucket=self.bucket)
            return True
        except ClientError as exc:
            if exc.response.get("Error", {}).get("Code") in {"404", "NoSuchBucket", "NotFound"}:
                return False
            raise self._error(exc, "open the bucket") from exc
        except BotoCoreError as exc:
            raise self._error(exc, "open the bucket") from exc

    # ------------------------------------------------------------------ writing

    def _upload(self, key: str, source: Path) -> None:
        """Upload a local file; multipart above :data:`MULTIPART_BYTES`. S3 makes the object visible only
        once complete, so a reader never sees half of it."""
        try:
            self.client.upload_file(str(source), self.bucket, self.object_key(key), Config=self.transfer)
        except (ClientError, BotoCoreError) as exc:
            raise self._error(exc, f"upload {key}") from exc
        except S3UploadFailedError as exc:  # boto3's transfer wraps the client's error
            cause = exc.__context__ if isinstance(exc.__context__, (ClientError, BotoCoreError)) else exc
            raise self._error(cause, f"upload {key}") from exc

    def _scratch_file(self) -> Path:
        """A fresh local file name for an object on its way up."""
        folder = self.local.path(f"{STAGING_PREFIX}s3-writes")
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{uuid.uuid4().hex}.part"

    @contextmanager
    def open_write(self, key: str) -> Iterator[BinaryIO]:
        """Write ``key``: the object appears only if the block completes (written locally, then uploaded)."""
        if is_staging_key(key):
            with self.local.open_write(key) as handle:
                yield handle
            return
        scratch = self._scratch_file()
        try:
            with open(scratch, "wb") as handle:
                yield handle
            self._upload(key, scratch)
        finally:
            scratch.unlink(missing_ok=True)

    def put_stream(self, key: str, chunks, max_bytes: int | None = None) -> StoredFile:
        """Store an iterable of byte chunks under ``key``; over ``max_bytes`` nothing is kept."""
        if is_staging_key(key):
            return self.local.put_stream(key, chunks, max_bytes)
        return write_chunks(self, key, chunks, max_bytes)

    def put_file(self, key: str, source: Path) -> StoredFile:
        """Upload the local file ``source`` to ``key`` (it stays where it is)."""
        if is_staging_key(key):
            return self.local.put_file(key, source)
        size, sha = _sha256_of(Path(source))
        self._upload(key, Path(source))
        return StoredFile(key, size, sha)

    def move_in(self, key: str, source: Path) -> StoredFile:
        """Upload the local file ``source`` (e.g. from a staging folder) to ``key`` and remove it."""
        if is_staging_key(key):
            return self.local.move_in(key, source)
        stored = self.put_file(key, source)
        Path(source).unlink(missing_ok=True)
        return stored

    def staging(self) -> tuple[str, Path]:
        """A fresh, empty staging folder on the local disk (key and path), as LocalStorage gives."""
        return self.local.staging()

    # ------------------------------------------------------------------ reading

    def path(self, key: str) -> Path:
        """The local file of a staging key; a durable object has none (use :meth:`local_path`)."""
        if is_staging_key(key):
            return self.local.path(key)
        raise StorageError(f"{key} is an object in s3://{self.bucket}, not a local file: read it with "
                           "local_path(), fetch() or open_range()")

    def exists(self, key: str) -> bool:
        if is_staging_key(key):
            return self.local.exists(key)
        return self._head(key) is not None

    def size(self, key: str) -> int:
        """Size of ``key`` in bytes; FileNotFoundError when there is no such object."""
        if is_staging_key(key):
            return self.local.size(key)
        head = self._head(key)
        if head is None:
            raise FileNotFoundError(key)
        return int(head["ContentLength"])

    def open_range(self, key: str, start: int = 0, length: int | None = None) -> Iterator[bytes]:
        """The bytes of ``key`` from ``start``, ``length`` of them (all to the end when None), in chunks."""
        if is_staging_key(key):
            yield from self.local.open_range(key, start, length)
            return
        if length == 0:
            return
        wanted = f"bytes={start}-" + ("" if length is None else str(start + length - 1))
        try:
            body = self.client.get_object(Bucket=self.bucket, Key=self.object_key(key), Range=wanted)["Body"]
            try:
                yield from body.iter_chunks(BLOCK)
            finally:
                body.close()
        except (ClientError, BotoCoreError) as exc:
            raise self._missing(exc, key, "read") from exc

    def read_bytes(self, key: str) -> bytes:
        """The whole object (for small ones: reports, traits)."""
        return b"".join(self.open_range(key))

    def fetch(self, key: str, destination: Path) -> Path:
        """Download ``key`` to the local file ``destination`` (written beside it, then renamed)."""
        if is_staging_key(key):
            return self.local.fetch(key, destination)
        destination = Path(destination)
        destination.parent.mkdir(parents=True, exist_ok=True)
        partial = destination.with_name(f".{destination.name}.{uuid.uuid4().hex}.part")
        try:
            self.client.download_file(self.bucket, self.object_key(key), str(partial), Config=self.transfer)
            os.replace(partial, destination)
        except (ClientError, BotoCoreError) as exc:
            raise self._missing(exc, key, "download") from exc
        finally:
            partial.unlink(missing_ok=True)
        return destination

    def local_path(self, key: str, cache_dir: Path | None = None) -> Path:
        """A local file with the content of ``key``: downloaded once into ``cache_dir`` (default
        ``<local_root>/cache``) and reused while the object's ETag is unchanged; the folder is kept under
        ``cache_bytes``, the least recently used files out first (:mod:`phenomvs.store.cache`); the folder
        is walked for that on the first download and whenever the bytes downloaded since may pass the cap."""
        if is_staging_key(key):
            return self.local.path(key)
        head = self._head(key)
        if head is None:
            raise FileNotFoundError(key)
        cache_root = Path(cache_dir or self.local.root / "cache")
        cached = cache_root.joinpath(*PurePosixPath(key).parts)
        tag_file = cache.sidecar(cached)
        etag = str(head.get("ETag", ""))
        if cached.is_file() and tag_file.is_file() and tag_file.read_text() == etag:
            cache.touch(cached)
            return cached
        self.fetch(key, cached)
        tag_file.write_text(etag)
        used = self._cache_used.get(cache_root)
        used = None if used is None else used + cached.stat().st_size
        if used is None or used > self.cache_bytes:
            used = cache.prune(cache_root, self.cache_bytes, keep=cached).remaining
        self._cache_used[cache_root] = used
        return cached

    def presigned_url(self, key: str, seconds: int, filename: str | None = None,
                      media_type: str | None = None) -> str:
        """A URL that lets anyone holding it GET ``key`` for ``seconds``; the response carries ``filename``
        as an attachment and ``media_type`` as its Content-Type. Signed locally: no request is made."""
        params = {"Bucket": self.bucket, "Key": self.object_key(key)}
        if filename:
            params["ResponseContentDisposition"] = f'attachment; filename="{filename}"'
        if media_type:
            params["ResponseContentType"] = media_type
        try:
            return self.client.generate_presigned_url("get_object", Params=params, ExpiresIn=int(seconds))
        except BotoCoreError as exc:
            raise self._error(exc, f"sign a URL for {key}") from exc

    # ------------------------------------------------------------------ deleting

    def delete(self, key: str) -> None:
        if is_staging_key(key):
            self.local.delete(key)
            return
        try:
            self.client.delete_object(Bucket=self.bucket, Key=self.object_key(key))
        except (ClientError, BotoCoreError) as exc:
            raise self._error(exc, f"delete {key}") from exc

    def keys_under(self, prefix: str) -> Iterator[tuple[str, int]]:
        """``(key, size in bytes)`` of every object under the folder key ``prefix``."""
        folder = self.object_key(prefix).rstrip("/") + "/"
        strip = len(self.prefix) + 1 if self.prefix else 0
        try:
            for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=folder):
                for item in page.get("Contents", []):
                    yield item["Key"][strip:], int(item["Size"])
        except (ClientError, BotoCoreError) as exc:
            raise self._error(exc, f"list {prefix}") from exc

    def delete_prefix(self, prefix: str) -> None:
        """Remove every object under ``prefix`` (a folder key), and the local work copy of it if any."""
        self.local.delete_prefix(prefix)
        if is_staging_key(prefix):
            return
        self._delete_objects([self.object_key(key) for key, _ in self.keys_under(prefix)], f"delete {prefix}")

    def _delete_objects(self, object_keys: list[str], what: str) -> None:
        """Delete objects by their full keys, in batches of the most one S3 call takes."""
        for first in range(0, len(object_keys), DELETE_BATCH):
            batch = [{"Key": key} for key in object_keys[first:first + DELETE_BATCH]]
            try:
                self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": batch, "Quiet": True})
            except (ClientError, BotoCoreError) as exc:
                raise self._error(exc, what) from exc

    # ------------------------------------------------------------------ job working directories

    def work_dir(self, prefix: str) -> Path:
        """A fresh, empty local folder where one run of a stage of the job at ``prefix`` works. Fresh per run,
        so two workers on one machine never share one, and nothing stale from an earlier run is read."""
        folder = self.local.root / "work" / uuid.uuid4().hex
        folder.mkdir(parents=True)
        return folder

    def materialize(self, prefix: str, folder: Path) -> int:
        """Download the objects under ``prefix`` into ``folder`` (``prefix/a/b`` -> ``folder/a/b``): the outputs
        of a job's earlier stages, made on any machine. Returns how many."""
        fetched = 0
        for key, _ in self.keys_under(prefix):
            self.fetch(key, Path(folder).joinpath(*PurePosixPath(key[len(prefix):].lstrip("/")).parts))
            fetched += 1
        return fetched

    def publish(self, prefix: str, folder: Path) -> int:
        """Make ``folder`` the content of ``prefix`` (a stage's outputs): its files are uploaded, and objects
        under ``prefix`` it lacks (left by an earlier run) are deleted. Returns the number uploaded."""
        folder = Path(folder)
        files = sorted(p for p in folder.rglob("*") if p.is_file() and not p.is_symlink())
        wanted = {f"{prefix}/{p.relative_to(folder).as_posix()}" for p in files}
        self._delete_objects([self.object_key(key) for key, _ in self.keys_under(prefix) if key not in wanted],
                             f"replace {prefix}")
        for file in files:
            self._upload(f"{prefix}/{file.relative_to(folder).as_posix()}", file)
        return len(files)

    def release_work(self, folder: Path) -> None:
        """Remove a folder of :meth:`work_dir` once its run is over (the bucket keeps what was published)."""
        shutil.rmtree(folder, ignore_errors=True)

    # ------------------------------------------------------------------ health

    def problem(self) -> str | None:
        """Why the store cannot be used now (one line), or None when the bucket answers and the local side is
        writable (for ``/readyz``)."""
        try:
            if not self._bucket_exists(self.probe_client):
                return str(self._missing_bucket("use the store"))
        except StorageError as exc:
            return str(exc)
        return self.local.problem()

    def ok(self) -> bool:
        return self.problem() is None
