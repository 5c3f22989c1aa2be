"""Resumable chunked upload of a photo set into a photo capture.

1. ``POST …/captures/{capture_id}/uploads`` with the file list (name, size, SHA-256): the upload, its part
   size and each file's part count. The same list again (same user, capture) resumes the open upload.
2. ``PUT …/uploads/{chunked_id}/files/{file_index}/parts/{part_number}`` with the part's bytes
   (``application/octet-stream``), in any order and in parallel; its length must be the declared one. A part
   sent twice replaces the first.
3. ``GET …/uploads/{chunked_id}``: what has been received (and what is missing).
4. ``POST …/uploads/{chunked_id}/commit``: each file assembled, its size and SHA-256 verified, then the same
   content checks as the plain photo upload; all photos are stored in the capture, or none. A commit
   retried after it succeeded answers the first result again.

Parts live under the upload's staging prefix in the storage and as rows in the database, so a restarted
API loses nothing already received; uploads idle for ``PHENOMVS_UPLOAD_STALE_S`` seconds (default 1 day)
and never committed are swept.
"""

from __future__ import annotations

import hashlib
import os
import re
import uuid
from datetime import datetime, timezone
from pathlib import PurePosixPath
from typing import Annotated

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field
from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError

from phenomvs.store import chunked
from phenomvs.store.access import Conflict, get_in_project
from phenomvs.store.models import Capture, CaptureSource, Role
from phenomvs.store.retention import check_quota
from phenomvs.store.upload_models import ChunkedUpload, ChunkedUploadFile, ChunkedUploadPart, UploadState
from phenomvs.store.uploads import UploadRejected, UploadTooLarge, safe_name
from phenomvs_api import intake
from phenomvs_api.deps import DB, Member, Viewer, caller_access, settings, storage
from phenomvs_api.errors import ApiError, responses
from phenomvs_api.routers.captures import artifact_out
from phenomvs_api.schemas import CaptureOut
from phenomvs_api.streaming import Received, ReceivedFile

router = APIRouter(prefix="/projects/{project_id}", tags=["uploads"], responses=responses(400, 401, 404, 422))
MIN_PART_SIZE = 1024
DEFAULT_PART_SIZE = 8 << 20
MAX_PART_SIZE = 64 << 20
SHA256 = re.compile(r"^[0-9a-f]{64}$")


class DeclaredFile(BaseModel):
    name: Annotated[str, Field(min_length=1, max_length=255, description="path in the set: upper/img_001.jpg")]
    size: Annotated[int, Field(ge=1, description="bytes")]
    sha256: Annotated[str, Field(pattern=SHA256.pattern, description="SHA-256 of the whole file, lower-case hex")]


class UploadCreate(BaseModel):
    files: Annotated[list[DeclaredFile], Field(min_length=1)]
    part_size: Annotated[int, Field(ge=MIN_PART_SIZE, le=MAX_PART_SIZE, description="bytes per part")] = \
        DEFAULT_PART_SIZE


class FileStatus(BaseModel):
    index: int
    name: str
    size: int
    sha256: str
    parts: int
    received: list[int]


class UploadOut(BaseModel):
    id: int
    capture_id: int
    state: UploadState
    part_size: int
    files: list[FileStatus]
    received_bytes: int
    total_bytes: int
    missing_parts: int
    created_at: datetime
    updated_at: datetime
    result: dict | None = None


class PartOut(BaseModel):
    file_index: int
    part_number: int
    size: int
    sha256: str


def _now() -> datetime:
    return datetime.now(timezone.utc)


def _status(db, upload: ChunkedUpload) -> UploadOut:
    files = list(db.scalars(select(ChunkedUploadFile).where(ChunkedUploadFile.upload_id == upload.id)
                            .order_by(ChunkedUploadFile.index)))
    parts = list(db.execute(select(ChunkedUploadPart.file_index, ChunkedUploadPart.part_number, ChunkedUploadPart.size)
                            .where(ChunkedUploadPart.upload_id == upload.id)))
    received: dict[int, list[int]] = {}
    for file_index, number, _ in parts:
        received.setdefault(file_index, []).append(number)
    out = [FileStatus(index=f.index, name=f.name, size=f.size, sha256=f.sha256, parts=f.parts,
                      received=sorted(received.get(f.index, []))) for f in files]
    return UploadOut(id=upload.id, capture_id=upload.capture_id, state=upload.state, part_size=upload.part_size,
                     files=out, received_bytes=sum(p[2] for p in parts), total_bytes=sum(f.size for f in files),
                     missing_parts=sum(f.parts - len(f.received) for f in out), created_at=upload.created_at,
                     updated_at=upload.updated_at, result=upload.result)


def _upload(db, access, upload_id: int) -> ChunkedUpload:
    return get_in_project(db, ChunkedUpload, upload_id, access.project.id, "upload")


@router.post("/captures/{capture_id}/uploads", status_code=201, response_model=UploadOut,
             summary="Start (or resume) a chunked upload of a photo set", responses=responses(403, 409, 413))
def create_upload(capture_id: int, body: UploadCreate, request: Request, access: Member, db: DB):
    capture = get_in_project(db, Capture, capture_id, access.project.id, "capture")
    if capture.source != CaptureSource.photos:
        raise Conflict(f"capture {capture_id} is a {capture.source.value} capture; chunked uploads take photos")
    config = settings(request)
    names = [safe_name(f.name) for f in body.files]
    if len({n.lower() for n in names}) != len(names):
        raise UploadRejected("the same file name twice in one upload", "duplicate_name")
    if len(body.files) > config.max_images:
        raise UploadRejected(f"an upload holds at most {config.max_images} files, got {len(body.files)}",
                             "too_many_files")
    total = sum(f.size for f in body.files)
    if total > config.max_upload_bytes:
        raise UploadTooLarge(f"the files total {total} bytes, over the limit of {config.max_upload_bytes} bytes")
    check_quota(db, access.project, total)  # again at commit, with what the capture then holds
    intake.ensure_disk_space(config.storage_dir, total)  # the parts are staged on the local disk
    declared = [(n, f.size, f.sha256) for n, f in zip(names, body.files)]
    digest = chunked.manifest_digest(declared, body.part_size)
    # Sweep on the way (cheap, and needs no scheduler): idle uploads of every project older than the limit.
    chunked.sweep_stale(db, storage(request), config.upload_stale_s)
    existing = db.scalar(select(ChunkedUpload).where(
        ChunkedUpload.capture_id == capture.id, ChunkedUpload.created_by == access.user.id,
        ChunkedUpload.manifest_sha256 == digest, ChunkedUpload.state == UploadState.open))
    if existing is not None:
        db.commit()
        return _status(db, existing)
    upload = ChunkedUpload(project_id=capture.project_id, capture_id=capture.id, created_by=access.user.id,
                           state=UploadState.open, part_size=body.part_size, manifest_sha256=digest,
                           staging_key=f"tmp/chunked/{uuid.uuid4().hex}")
    db.add(upload)
    db.flush()
    db.add_all(ChunkedUploadFile(upload_id=upload.id, index=i, name=name, size=size, sha256=sha,
                                 parts=chunked.part_count(size, body.part_size))
               for i, (name, size, sha) in enumerate(declared))
    db.commit()
    return _status(db, upload)


@router.get("/uploads/{chunked_id}", response_model=UploadOut, summary="A chunked upload: the parts received")
def get_upload(chunked_id: int, access: Viewer, db: DB):
    return _status(db, _upload(db, access, chunked_id))


_PART_BODY = {"requestBody": {"required": True, "content": {"application/octet-stream": {
    "schema": {"type": "string", "format": "binary"}}}}}


@router.put("/uploads/{chunked_id}/files/{file_index}/parts/{part_number}", response_model=PartOut,
            openapi_extra=_PART_BODY, summary="Send one part of one file (any order, in parallel)",
            responses=responses(403, 409, 413))
async def put_part(project_id: int, chunked_id: int, file_index: int, part_number: int, request: Request):
    # Sessions of its own, each closed before or after the body streams: a part of 64 MiB on a slow link
    # must not hold one of the request sessions (and their gate) while it arrives.
    sessions = request.app.state.sessions

    def look_up() -> tuple[str, int]:
        with sessions() as db:
            access = caller_access(request, db, project_id, Role.member)
            upload = _upload(db, access, chunked_id)
            if upload.state != UploadState.open:
                raise Conflict(f"upload {chunked_id} is {upload.state.value}; it takes no more parts")
            file = db.scalar(select(ChunkedUploadFile).where(ChunkedUploadFile.upload_id == upload.id,
                                                             ChunkedUploadFile.index == file_index))
            if file is None:
                raise ApiError(404, "not_found", f"upload {chunked_id} has no file {file_index}")
            if not 1 <= part_number <= file.parts:
                raise ApiError(404, "not_found", f"file {file_index} of upload {chunked_id} has parts 1 to "
                               f"{file.parts}")
            return upload.staging_key, chunked.part_length(file.size, upload.part_size, part_number)

    staging_key, expected = await run_in_threadpool(look_up)
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) != expected:
        raise UploadRejected(f"part {part_number} of file {file_index} must be {expected} bytes, "
                             f"Content-Length says {length}", "wrong_part_size")
    store = storage(request)
    digest, size = hashlib.sha256(), 0
    with store.open_write(chunked.part_key(staging_key, file_index, part_number)) as handle:
        async for chunk in request.stream():
            size += len(chunk)
            if size > expected:
                raise UploadTooLarge(f"part {part_number} of file {file_index} is longer than its {expected} bytes")
            digest.update(chunk)
            handle.write(chunk)
        if size != expected:
            raise UploadRejected(f"part {part_number} of file {file_index} has {size} bytes, expected {expected}",
                                 "wrong_part_size")

    def record() -> PartOut:
        values = dict(size=size, sha256=digest.hexdigest(), received_at=_now())
        where = (ChunkedUploadPart.upload_id == chunked_id, ChunkedUploadPart.file_index == file_index,
                 ChunkedUploadPart.part_number == part_number)
        with sessions() as db:
            if db.execute(update(ChunkedUploadPart).where(*where).values(**values)).rowcount == 0:
                try:
                    with db.begin_nested():
                        db.add(ChunkedUploadPart(upload_id=chunked_id, file_index=file_index,
                                                 part_number=part_number, **values))
                except IntegrityError:  # the same part sent twice at once: the other one landed first
                    db.execute(update(ChunkedUploadPart).where(*where).values(**values))
            db.execute(update(ChunkedUpload).where(ChunkedUpload.id == chunked_id).values(updated_at=_now()))
            db.commit()
        return PartOut(file_index=file_index, part_number=part_number, size=size, sha256=values["sha256"])

    return await run_in_threadpool(record)


@router.post("/uploads/{chunked_id}/commit", response_model=UploadOut,
             summary="Assemble, verify (size, SHA-256, image content) and attach the photos to the capture",
             responses=responses(403, 409, 413, 415))
def commit_upload(chunked_id: int, request: Request, access: Member, db: DB):
    upload = _upload(db, access, chunked_id)
    if upload.state == UploadState.committed:
        return _status(db, upload)
    status = _status(db, upload)
    if upload.state != UploadState.open:
        raise Conflict(f"upload {chunked_id} is {upload.state.value}")
    if status.missing_parts:
        missing = {f.name: f.parts - len(f.received) for f in status.files if f.parts > len(f.received)}
        raise ApiError(409, "incomplete_upload", f"{status.missing_parts} part(s) still missing; send them, "
                       "then commit again", detail={"missing_parts": missing})
    # Only one commit runs: the state moves open → committing in one conditional update.
    if db.execute(update(ChunkedUpload).where(ChunkedUpload.id == upload.id, ChunkedUpload.state == UploadState.open)
                  .values(state=UploadState.committing, updated_at=_now())).rowcount != 1:
        db.rollback()
        raise Conflict(f"upload {chunked_id} is being committed by another request")
    db.commit()
    config, store = settings(request), storage(request)
    assembled_key = f"{upload.staging_key}/assembled"
    bad_file: int | None = None
    try:
        received = Received()
        for file in status.files:
            target = store.path(f"{assembled_key}/{file.index:05d}{PurePosixPath(file.name).suffix}")
            size, sha = chunked.assemble(store, upload.staging_key, file.index, file.parts, target)
            if size != file.size or sha != file.sha256:
                bad_file = file.index
                raise UploadRejected(f"{file.name}: the assembled file has SHA-256 {sha[:12]}… ({size} bytes), "
                                     f"not the declared {file.sha256[:12]}… ({file.size} bytes); send its parts "
                                     "again", "checksum_mismatch")
            received.files.append(ReceivedFile(field="files", name=file.name, path=target, size=size, sha256=sha))
        capture = db.get(Capture, upload.capture_id)
        files, skipped = intake.check_photos(received, store.path(assembled_key), config)
        rows = intake.store(db, store, capture, files, config.max_images)
        db.flush()
        result = {"capture": CaptureOut.model_validate(capture).model_dump(mode="json"),
                  "added": [artifact_out(r).model_dump(mode="json") for r in rows], "skipped": skipped}
        upload.state, upload.result, upload.committed_at, upload.updated_at = (UploadState.committed, result,
                                                                                _now(), _now())
        intake.commit_or_unstore(db, store, rows)
    except BaseException:
        db.rollback()
        db.execute(update(ChunkedUpload).where(ChunkedUpload.id == upload.id).values(state=UploadState.open))
        for file in status.files:
            # A one-part file was moved, not copied: put it back where it came from if it is still there.
            part = store.path(chunked.part_key(upload.staging_key, file.index, 1))
            moved = store.path(f"{assembled_key}/{file.index:05d}{PurePosixPath(file.name).suffix}")
            if file.parts == 1 and not part.exists() and moved.exists():
                os.replace(moved, part)
            lost = file.parts == 1 and not part.exists()
            if file.index == bad_file or lost:  # dropped: the client sends its parts again, then commits again
                db.execute(delete(ChunkedUploadPart).where(ChunkedUploadPart.upload_id == upload.id,
                                                           ChunkedUploadPart.file_index == file.index))
                store.delete_prefix(f"{upload.staging_key}/{file.index}")
        db.commit()
        store.delete_prefix(assembled_key)
        raise
    store.delete_prefix(upload.staging_key)
    return _status(db, upload)


@router.delete("/uploads/{chunked_id}", status_code=204, summary="Abort a chunked upload and drop its parts",
               responses=responses(403, 409))
def abort_upload(chunked_id: int, request: Request, access: Member, db: DB):
    upload = _upload(db, access, chunked_id)
    if upload.state == UploadState.committed:
        raise Conflict(f"upload {chunked_id} is committed; delete its photos from the capture instead")
    storage(request).delete_prefix(upload.staging_key)
    db.delete(upload)
    db.commit()


# ------------------------------------------------------------------ the sweep in the API process

SWEEP_EVERY_S = 600.0


def sweep_once(app) -> list[int]:  # noqa: ANN001 - the FastAPI app
    """Remove stale uncommitted uploads (idle longer than ``PHENOMVS_UPLOAD_STALE_S``); their ids."""
    with app.state.sessions() as db:
        swept = chunked.sweep_stale(db, app.state.storage, app.state.settings.upload_stale_s)
        db.commit()
    return swept


async def sweeper_task(app) -> None:  # noqa: ANN001 - the FastAPI app
    """Sweep every ``SWEEP_EVERY_S`` seconds until cancelled (started by the app's lifespan)."""
    import asyncio
    import logging

    while True:
        try:
            swept = await run_in_threadpool(sweep_once, app)
            if swept:
                logging.getLogger("phenomvs.api.uploads").info("swept stale uploads %s", swept)
        except Exception:  # noqa: BLE001 - a database hiccup must not end the loop
            logging.getLogger("phenomvs.api.uploads").exception("upload sweep failed; trying again")
        await asyncio.sleep(getattr(app.state, "upload_sweep_s", SWEEP_EVERY_S))
