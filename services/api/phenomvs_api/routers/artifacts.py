"""Artifacts: every stored file (uploads and stage outputs), listed and downloaded with HTTP Range and ETag.

On S3 a download answers ``307`` to a presigned URL of the object (the bytes do not pass through the API),
unless ``S3_REDIRECT_DOWNLOADS=0``: then the API streams the object, Range included, as it does a local file.
"""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Header, Request, Response
from fastapi.responses import RedirectResponse, StreamingResponse
from sqlalchemy import select

from phenomvs.store.access import NotFound, get_in_project
from phenomvs.store.models import Artifact, Job
from phenomvs_api.deps import DB, Paging, Viewer, paginate, settings, storage
from phenomvs_api.errors import ApiError, responses
from phenomvs_api.routers.captures import artifact_out
from phenomvs_api.schemas import ArtifactOut, Page

router = APIRouter(tags=["artifacts"], responses=responses(400, 401, 404, 422))
_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


@router.get("/projects/{project_id}/jobs/{job_id}/artifacts", summary="List a job's outputs",
            response_model=Page[ArtifactOut])
def list_job_artifacts(job_id: int, access: Viewer, db: DB, page: Paging):
    job = get_in_project(db, Job, job_id, access.project.id, "job")
    rows, cursor = paginate(db, select(Artifact).where(Artifact.job_id == job.id), Artifact.id, page)
    return Page(items=[artifact_out(a) for a in rows], next_cursor=cursor)


@router.get("/projects/{project_id}/artifacts/{artifact_id}", summary="Describe an artifact",
            response_model=ArtifactOut)
def get_artifact(artifact_id: int, access: Viewer, db: DB):
    return artifact_out(get_in_project(db, Artifact, artifact_id, access.project.id, "artifact"))


def byte_range(header: str | None, size: int) -> tuple[int, int] | None:
    """The (first, last) byte of a single ``Range: bytes=`` request, None to send the whole file.

    A syntactically invalid or multi-range header is ignored (RFC 9110 allows serving 200 instead);
    a range that starts past the end raises 416.
    """
    if not header:
        return None
    match = _RANGE.match(header.strip())
    if not match or (not match.group(1) and not match.group(2)):
        return None
    first, last = match.group(1), match.group(2)
    if first == "":  # the last N bytes
        n = int(last)
        if n == 0:
            raise ApiError(416, "range_not_satisfiable", f"empty suffix range; the file has {size} bytes",
                           headers={"Content-Range": f"bytes */{size}"})
        return max(0, size - n), size - 1
    start = int(first)
    end = min(int(last), size - 1) if last else size - 1
    if start >= size or (last and int(last) < start):
        raise ApiError(416, "range_not_satisfiable", f"range {header.strip()!r} is outside the file's {size} bytes",
                       headers={"Content-Range": f"bytes */{size}"})
    return start, end


# The file goes out as its own media type (image/jpeg, application/ply, application/json ...): any type.
_ANY_FILE = {"*/*": {"schema": {"type": "string", "format": "binary"}}}
_DOWNLOAD = {**responses(416), 200: {"content": _ANY_FILE, "description": "the whole file, as its own media type"},
             206: {"content": _ANY_FILE, "description": "the requested byte range"},
             304: {"description": "not modified (If-None-Match)"}}


@router.get("/projects/{project_id}/artifacts/{artifact_id}/content", operation_id="download_artifact",
            summary="Download an artifact (single-range Range requests: 206, or 416; ETag = SHA-256)",
            response_class=Response, responses=_DOWNLOAD)
@router.head("/projects/{project_id}/artifacts/{artifact_id}/content", operation_id="head_artifact",
             summary="An artifact's size, type and ETag without its body", response_class=Response,
             responses=_DOWNLOAD)
def download_artifact(artifact_id: int, request: Request, access: Viewer, db: DB,
                      range_: Annotated[str | None, Header(alias="range")] = None,
                      if_none_match: Annotated[str | None, Header()] = None,
                      if_range: Annotated[str | None, Header()] = None):
    artifact = get_in_project(db, Artifact, artifact_id, access.project.id, "artifact")
    store, config = storage(request), settings(request)
    try:
        size = store.size(artifact.path)
    except FileNotFoundError:
        raise NotFound(f"the file of artifact {artifact_id} is missing from storage") from None
    etag = f'"{artifact.sha256}"'
    filename = artifact.name.rsplit("/", 1)[-1]
    headers = {"ETag": etag, "Accept-Ranges": "bytes", "Cache-Control": "private, max-age=0",
               "Content-Disposition": f"attachment; filename=\"{filename}\""}
    if if_none_match and (if_none_match.strip() == "*" or etag in [t.strip() for t in if_none_match.split(",")]):
        return Response(status_code=304, headers=headers)
    if request.method == "GET" and config.s3_redirect_downloads:
        # 307 keeps the method and the Range header on the way to the store, which answers 206 itself.
        url = store.presigned_url(artifact.path, config.s3_presign_s, filename, artifact.media_type)
        if url is not None:
            return RedirectResponse(url, status_code=307, headers={"ETag": etag, "Cache-Control": "no-store"})
    wanted = byte_range(range_, size) if (not if_range or if_range.strip() == etag) else None
    if wanted is None:
        start, end, status = 0, size - 1, 200
    else:
        (start, end), status = wanted, 206
        headers["Content-Range"] = f"bytes {start}-{end}/{size}"
    length = max(0, end - start + 1)
    headers["Content-Length"] = str(length)
    if request.method == "HEAD":
        return Response(status_code=status, headers=headers, media_type=artifact.media_type)
    return StreamingResponse(store.open_range(artifact.path, start, length), status_code=status, headers=headers,
                             media_type=artifact.media_type)
