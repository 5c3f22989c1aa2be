"""Captures: one photo set or point cloud of one plant at one time, and their uploads."""

from __future__ import annotations

from dataclasses import replace
from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import func, select

from phenomvs.store.access import Conflict, NotFound, get_in_project
from phenomvs.store.models import Artifact, Capture, CaptureKind, CaptureSource, Job, JobState, Plant
from phenomvs.store.times import as_utc
from phenomvs_api import intake, streaming
from phenomvs_api.deps import DB, Member, Paging, Viewer, gated_session, member_access, paginate, settings, storage
from phenomvs_api.errors import responses
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.schemas import ArtifactOut, CaptureCreate, CaptureOut, Page, UploadOut

router = APIRouter(prefix="/projects/{project_id}/captures", tags=["captures"], responses=responses(400, 401, 404, 422))

_MULTIPART = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {"schema": {
                "type": "object",
                "properties": {
                    "group": {"type": "string", "description": "group of the files after it (default: the "
                              "folder in the file name, else 'default')"},
                    "files": {"type": "array", "items": {"type": "string", "format": "binary"},
                              "description": "JPEG/PNG/TIFF images or zips of them (any field name)"},
                }}},
            "application/zip": {"schema": {"type": "string", "format": "binary"}},
        },
    },
    "parameters": [{"name": "Idempotency-Key", "in": "header", "required": False, "schema": {"type": "string"}},
                   {"name": "filename", "in": "query", "required": False, "schema": {"type": "string"},
                    "description": "name of a raw (non-multipart) body"}],
}
_CLOUD = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {"schema": {"type": "object", "properties": {
                "file": {"type": "string", "format": "binary",
                         "description": "one .ply .pcd .las .laz .xyz .txt .csv or .pts file"}}}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    },
    "parameters": _MULTIPART["parameters"],
}


def artifact_out(row: Artifact) -> ArtifactOut:
    return ArtifactOut.model_validate(row).model_copy(
        update={"url": f"/api/v1/projects/{row.project_id}/artifacts/{row.id}/content"})


def artifact_paths(db, capture_ids: list[int]) -> list[str]:
    if not capture_ids:
        return []
    return list(db.scalars(select(Artifact.path).where(Artifact.capture_id.in_(capture_ids))))


def delete_files(request: Request, project_id: int, capture_ids: list[int], paths: list[str]) -> None:
    """Remove the files of deleted captures (after their rows are gone: orphans are harmless, dangling rows not)."""
    store = storage(request)
    for path in paths:
        store.delete(path)
    for capture_id in capture_ids:
        store.delete_prefix(f"projects/{project_id}/captures/{capture_id}")


@router.post("", status_code=201, summary="Create a capture of a plant", response_model=CaptureOut,
             responses=responses(403))
def create_capture(body: CaptureCreate, request: Request, access: Member, db: DB):
    idem = idempotency(request, db, access.user.id)
    if (replay := idem.replay(request_digest(request, body))) is not None:
        return replay
    plant = get_in_project(db, Plant, body.plant_id, access.project.id, "plant")
    capture = Capture(project_id=access.project.id, plant_id=plant.id, captured_at=body.captured_at, kind=body.kind,
                      source=body.source, groups={} if body.source == CaptureSource.photos else None,
                      notes=body.notes)
    db.add(capture)
    db.flush()
    answer = created(201, CaptureOut.model_validate(capture), idem,
                     f"/api/v1/projects/{access.project.id}/captures/{capture.id}")
    db.commit()
    return answer


@router.get("", summary="List captures, newest capture time last", response_model=Page[CaptureOut])
def list_captures(access: Viewer, db: DB, page: Paging,
                  plant_id: Annotated[int | None, Query(description="only this plant's")] = None,
                  from_: Annotated[datetime | None, Query(alias="from", description="captured at or after")] = None,
                  to: Annotated[datetime | None, Query(description="captured at or before")] = None):
    statement = select(Capture).where(Capture.project_id == access.project.id)
    if plant_id is not None:
        statement = statement.where(Capture.plant_id == plant_id)
    if from_ is not None:
        statement = statement.where(Capture.captured_at >= as_utc(from_))
    if to is not None:
        statement = statement.where(Capture.captured_at <= as_utc(to))
    rows, cursor = paginate(db, statement, Capture.id, page)
    return Page(items=[CaptureOut.model_validate(c) for c in rows], next_cursor=cursor)


@router.get("/{capture_id}", summary="Get a capture", response_model=CaptureOut)
def get_capture(capture_id: int, access: Viewer, db: DB):
    return CaptureOut.model_validate(get_in_project(db, Capture, capture_id, access.project.id, "capture"))


@router.delete("/{capture_id}", status_code=204, summary="Delete a capture with its files, jobs and observations",
               responses=responses(403, 409))
def delete_capture(capture_id: int, access: Member, db: DB, request: Request):
    capture = get_in_project(db, Capture, capture_id, access.project.id, "capture")
    busy = db.scalar(select(Job.id).where(Job.capture_id == capture.id,
                                          Job.state.in_([JobState.queued, JobState.running])).limit(1))
    if busy is not None:
        raise Conflict(f"job {busy} of this capture is queued or running: cancel it first")
    paths = artifact_paths(db, [capture.id])
    db.delete(capture)
    db.commit()
    delete_files(request, access.project.id, [capture_id], paths)
    return Response(status_code=204)


@router.get("/{capture_id}/artifacts", summary="List a capture's files: its uploads, or with ?jobs=true also "
            "every job's outputs", response_model=Page[ArtifactOut])
def list_capture_artifacts(capture_id: int, access: Viewer, db: DB, page: Paging,
                           jobs: Annotated[bool, Query(description="include the outputs of its jobs")] = False):
    capture = get_in_project(db, Capture, capture_id, access.project.id, "capture")
    statement = select(Artifact).where(Artifact.capture_id == capture.id)
    if not jobs:
        statement = statement.where(Artifact.job_id.is_(None))
    rows, cursor = paginate(db, statement, Artifact.id, page)
    return Page(items=[artifact_out(a) for a in rows], next_cursor=cursor)


async def _upload(request: Request, project_id: int, capture_id: int, source: CaptureSource):
    """Shared body of the two upload routes: receive, replay or check, store all or nothing.

    No database session is held while the body streams (a photo set on a slow link takes minutes, and the
    request sessions are few): one checks the caller and the capture first, another stores the files.
    """
    access = await member_access(request, project_id)
    async with gated_session(request) as db:
        capture = await run_in_threadpool(get_in_project, db, Capture, capture_id, project_id, "capture")
    if capture.source != source:
        raise Conflict(f"capture {capture_id} is a {capture.source.value} capture: upload "
                       f"{'photos to …/photos' if capture.source == CaptureSource.photos else 'a cloud to …/cloud'}")
    config, store = settings(request), storage(request)
    staging_key, staging = store.staging()
    try:
        length = request.headers.get("content-length", "")
        if length.isdigit():
            intake.ensure_disk_space(staging, int(length))
        received = await streaming.receive(request, staging, max_bytes=config.max_upload_bytes,
                                           max_files=config.max_images,
                                           default_name=None)
        digest = request_digest(request, f"sha256:{received.sha256}")
        async with gated_session(request) as db:
            idem = idempotency(request, db, access.user.id)
            replay = await run_in_threadpool(idem.replay, digest)
        if replay is not None:
            return replay
        # The content checks decode every image: seconds of CPU for a large set, with no session held.
        if source == CaptureSource.photos:
            files, skipped = await run_in_threadpool(intake.check_photos, received, staging, config)
        else:
            files, skipped = [await run_in_threadpool(intake.check_cloud_upload, received)], []
        async with gated_session(request) as db:
            idem = replace(idem, db=db)  # the key and digest it checked, in the session that stores

            def store_all():
                target = db.get(Capture, capture_id)
                if target is None:  # deleted while the body streamed
                    raise NotFound(f"capture {capture_id} not found in project {project_id}")
                if source == CaptureSource.cloud:
                    # A plant capture is one cloud; a fruit capture may be two (pedicle up, then to the front).
                    most = 2 if target.kind == CaptureKind.fruit else 1
                    clouds = db.scalar(select(func.count()).select_from(Artifact).where(
                        Artifact.capture_id == target.id, Artifact.kind == "cloud", Artifact.job_id.is_(None)))
                    if clouds >= most:
                        raise Conflict(f"capture {target.id} already has its "
                                       f"{'two clouds' if most == 2 else 'cloud'}; make a new capture for another")
                rows = intake.store(db, store, target, files,
                                    config.max_images if source == CaptureSource.photos else None)
                body = UploadOut(capture=CaptureOut.model_validate(target), added=[artifact_out(r) for r in rows],
                                 skipped=skipped)
                answer = created(201, body, idem)
                intake.commit_or_unstore(db, store, rows)
                return answer

            try:
                return await run_in_threadpool(store_all)
            except BaseException:
                await run_in_threadpool(db.rollback)
                raise
    finally:
        store.delete_prefix(staging_key)


@router.post("/{capture_id}/photos", status_code=201, response_model=UploadOut, openapi_extra=_MULTIPART,
             summary="Upload photos: many images and/or zips of images in one multipart request",
             description="Each file is checked by content (JPEG, PNG or TIFF; decodable; at most "
                         "PHENOMVS_MAX_IMAGE_PIXELS pixels); zips are extracted safely. The body is refused "
                         "with 413 as soon as it passes PHENOMVS_MAX_UPLOAD_BYTES. All files are stored, or none.",
             responses=responses(403, 409, 413, 415))
async def upload_photos(project_id: int, capture_id: int, request: Request):
    return await _upload(request, project_id, capture_id, CaptureSource.photos)


@router.post("/{capture_id}/cloud", status_code=201, response_model=UploadOut, openapi_extra=_CLOUD,
             summary="Upload the point cloud of a cloud capture (PLY, PCD, LAS/LAZ or text)",
             description="The file is read in full: a header that does not match the data, or a cloud with "
                         "no finite point, is refused with 422.",
             responses=responses(403, 409, 413, 415))
async def upload_cloud(project_id: int, capture_id: int, request: Request):
    return await _upload(request, project_id, capture_id, CaptureSource.cloud)


