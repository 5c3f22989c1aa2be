"""Receive an upload body while it streams, refusing it at the size cap instead of after storing it.

FastAPI's ``UploadFile`` lets python-multipart spool the whole body first (to memory, then a temporary
file); a 4 GB mistake would fill the disk before any check ran. Here the route reads
``request.stream()`` itself: ``Content-Length`` is checked before the first byte is read, the bytes are
counted as they arrive (chunked bodies have no length), and each file part goes straight to a staging
folder. The SHA-256 of the whole body is kept for ``Idempotency-Key``.

Bodies accepted: ``multipart/form-data`` (any number of file parts; text fields such as ``group``),
or a raw file (``application/zip``, ``application/octet-stream`` ...) named by ``?filename=``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import Request
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

from phenomvs.store.uploads import UploadRejected, UploadTooLarge, safe_name

MAX_FIELD_BYTES = 4096
MAX_FIELDS = 64


@dataclass
class ReceivedFile:
    field: str  # the form field it came in (``files`` ...), or "" for a raw body
    name: str  # the client's file name, made safe (may hold folders: ``upper/img_001.jpg``)
    path: Path  # where it was staged
    size: int
    group: str | None = None  # the last ``group`` field sent before this file, if any
    sha256: str = ""


@dataclass
class Received:
    files: list[ReceivedFile] = field(default_factory=list)
    fields: dict[str, str] = field(default_factory=dict)
    size: int = 0
    #: SHA-256 of what was sent, independent of the multipart boundary (which a client draws anew for
    #: each retry): the fields, then each file's field, name and content hash, in order.
    sha256: str = ""


class _Parts:
    """python-multipart callbacks: headers of each part, then its bytes to a staged file or a field."""

    def __init__(self, staging: Path, max_files: int) -> None:
        self.staging, self.max_files = staging, max_files
        self.out = Received()
        self._header_field, self._header_value = bytearray(), bytearray()
        self._hasher = None
        self.canonical: list[str] = []
        self._headers: dict[str, bytes] = {}
        self._handle = None
        self._current: ReceivedFile | None = None
        self._field_name: str | None = None
        self._field_value = bytearray()
        self.error: Exception | None = None

    def callbacks(self) -> dict:
        return {"on_part_begin": self.part_begin, "on_header_field": self.header_field,
                "on_header_value": self.header_value, "on_header_end": self.header_end,
                "on_headers_finished": self.headers_finished, "on_part_data": self.part_data,
                "on_part_end": self.part_end}

    def part_begin(self) -> None:
        self._headers = {}

    def header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def header_end(self) -> None:
        self._headers[bytes(self._header_field).lower().decode("latin-1")] = bytes(self._header_value)
        self._header_field.clear()
        self._header_value.clear()

    def headers_finished(self) -> None:
        disposition, params = parse_options_header(self._headers.get("content-disposition", b""))
        if disposition != b"form-data" or b"name" not in params:
            raise UploadRejected("a multipart part lacks 'Content-Disposition: form-data; name=...'", "bad_multipart")
        name = params[b"name"].decode("utf-8", "replace")
        if b"filename" in params:
            if len(self.out.files) >= self.max_files:
                raise UploadRejected(f"more than {self.max_files} files in one request", "too_many_files")
            client_name = params[b"filename"].decode("utf-8", "replace")
            safe = safe_name(client_name)
            path = self.staging / f"{len(self.out.files):05d}"
            self._current = ReceivedFile(name, safe, path, 0, self.out.fields.get("group"))
            self._handle = open(path, "wb")
            self._hasher = hashlib.sha256()
        else:
            if len(self.out.fields) >= MAX_FIELDS:
                raise UploadRejected(f"more than {MAX_FIELDS} form fields", "bad_multipart")
            self._field_name, self._field_value = name, bytearray()

    def part_data(self, data: bytes, start: int, end: int) -> None:
        if self._handle is not None:
            self._handle.write(data[start:end])
            self._hasher.update(data[start:end])
            self._current.size += end - start
        else:
            self._field_value += data[start:end]
            if len(self._field_value) > MAX_FIELD_BYTES:
                raise UploadRejected(f"form field {self._field_name!r} is longer than {MAX_FIELD_BYTES} bytes",
                                     "bad_multipart")

    def part_end(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
            self._current.sha256 = self._hasher.hexdigest()
            self.out.files.append(self._current)
            self.canonical.append(f"file {self._current.field!r} {self._current.name!r} {self._current.sha256}")
            self._current = None
        elif self._field_name is not None:
            value = self._field_value.decode("utf-8", "replace").strip()
            self.out.fields[self._field_name] = value
            self.canonical.append(f"field {self._field_name!r} {value!r}")
            self._field_name = None

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


async def receive(request: Request, staging: Path, *, max_bytes: int, max_files: int,
                  default_name: str | None = None) -> Received:
    """Read the request body into ``staging``; over ``max_bytes`` raises UploadTooLarge at once.

    Raises UploadRejected for a malformed body. What it wrote stays in ``staging`` for the caller to
    delete (it owns the folder, and deletes it on every outcome).
    """
    length = request.headers.get("content-length")
    if length is not None:
        if not length.isdigit():
            raise UploadRejected("Content-Length is not a number", "bad_request")
        if int(length) > max_bytes:
            raise UploadTooLarge(f"the request body ({int(length)} bytes) is larger than the limit of "
                                 f"{max_bytes} bytes")
    content_type, params = parse_options_header(request.headers.get("content-type", ""))
    digest, size = hashlib.sha256(), 0

    async def chunks():
        nonlocal size
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_bytes:
                raise UploadTooLarge(f"the request body is larger than the limit of {max_bytes} bytes")
            digest.update(chunk)
            yield chunk

    if content_type == b"multipart/form-data":
        boundary = params.get(b"boundary")
        if not boundary:
            raise UploadRejected("multipart/form-data without a boundary", "bad_multipart")
        parts = _Parts(staging, max_files)
        parser = MultipartParser(boundary, parts.callbacks())
        try:
            async for chunk in chunks():
                parser.write(chunk)
            parser.finalize()
        except MultipartParseError as exc:
            raise UploadRejected(f"malformed multipart body ({' '.join(str(exc).split())[:120]})",
                                 "bad_multipart") from None
        finally:
            parts.close()
        received = parts.out
        received.sha256 = hashlib.sha256("\n".join(parts.canonical).encode()).hexdigest()
    else:
        if not content_type:
            raise UploadRejected("no Content-Type: send multipart/form-data, or the file with ?filename=",
                                 "bad_request")
        name = request.query_params.get("filename") or default_name
        if not name:
            raise UploadRejected("a raw upload body needs ?filename=NAME (the name tells the format)",
                                 "bad_request")
        path = staging / "00000"
        file = ReceivedFile("", safe_name(name), path, 0, request.query_params.get("group"))
        with open(path, "wb") as handle:
            async for chunk in chunks():
                handle.write(chunk)
                file.size += len(chunk)
        file.sha256 = digest.hexdigest()
        received = Received(files=[file])
        received.sha256 = hashlib.sha256(f"raw {file.name!r} {file.group!r} {file.sha256}".encode()).hexdigest()
    received.size = size
    return received
