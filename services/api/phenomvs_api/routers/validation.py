"""Validation: computed traits against manual measurements, a capture's cloud against a reference scan.

Manual measurements are stored per upload and matched on request to the computed observations (same
plant and trait, nearest capture within a tolerance): R², MAPE, MAE, RMSE and Bland–Altman per trait.
A reference cloud (LiDAR, structured light) is an artifact of kind ``reference`` of the capture; its
report registers the capture's latest plant cloud onto it and caches the metrics per pair.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import PurePosixPath
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from phenomvs.errors import PhenoMVSError
from phenomvs.report import to_jsonable
from phenomvs.store import growth_store
from phenomvs.store.access import Conflict, NotFound, get_in_project
from phenomvs.store.growth_models import ReferenceValidation
from phenomvs.store.models import Artifact, Capture, utcnow
from phenomvs.store.times import as_utc
from phenomvs_api import intake, streaming
from phenomvs_api.deps import DB, Member, Viewer, settings, storage
from phenomvs_api.errors import responses
from phenomvs_api.growth_schemas import ManualReportOut
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.routers.captures import artifact_out
from phenomvs_api.routers.environment import (
    PNG,
    FormatParam,
    GrowthUploadOut,
    delete_growth_upload,
    import_plant_table,
    png_response,
    table_upload_spec,
)
from phenomvs_api.schemas import ArtifactOut, Utc

router = APIRouter(prefix="/projects/{project_id}", tags=["validation"], responses=responses(400, 401, 404, 422))

REFERENCE_KIND = "reference"
#: The capture's cloud a reference is compared with: the traits stage's isolated, gravity-aligned plant.
PLANT_CLOUD_KIND = "plant_cloud"
_CLOUD_BODY = {
    "requestBody": {"required": True, "content": {
        "multipart/form-data": {"schema": {"type": "object", "properties": {
            "file": {"type": "string", "format": "binary",
                     "description": "one .ply .pcd .las .laz .xyz .txt .csv or .pts file, metres"}}}},
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
    }},
    "parameters": [{"name": "Idempotency-Key", "in": "header", "required": False, "schema": {"type": "string"}},
                   {"name": "filename", "in": "query", "required": False, "schema": {"type": "string"},
                    "description": "name of a raw (non-multipart) body"}],
}


class ReferenceReportOut(BaseModel):
    capture_id: int
    reference: ArtifactOut
    cloud: ArtifactOut = Field(description="the capture's latest plant cloud (traits stage output)")
    cached: bool = Field(description="true: read from an earlier computation of this pair")
    computed_at: Utc
    metrics: dict[str, Any] = Field(description="hausdorff and chamfer (m, TRAITS.md), f_score / precision / "
                                                "recall at 5mm and 10mm, points of each cloud, registration")


# ----------------------------------------------------------------- manual measurements


@router.post("/validation/manual", status_code=201, response_model=GrowthUploadOut,
             responses=responses(403, 413, 415),
             summary="Upload manual measurements (plant, date, trait, value, unit): all stored, or none",
             description="CSV or JSON records `plant` (a code of the project's plants), `captured_at` or `date` "
                         "(a bare date is its noon), `trait` (a scalar key of TRAITS.md), `value`, `unit` (cm, mm, "
                         "m ... converted to SI). A bad upload answers 422 with every bad record in "
                         "`detail.problems` and stores nothing.",
             openapi_extra=table_upload_spec("plant,date,trait,value,unit\n1-1,2026-05-02,plant_height,42.5,cm\n"))
async def upload_manual(request: Request, access: Member, db: DB,
                        timezone: Annotated[str | None, Query(max_length=64)] = None):
    from phenomvs.growth import parse_observations

    return await import_plant_table(request, access, db,
                                    lambda source, name: parse_observations(source, timezone=timezone, name=name),
                                    growth_store.store_manual, timezone)


@router.delete("/validation/manual/uploads/{upload_id}", status_code=204, responses=responses(403),
               summary="Delete an import of manual measurements with all its values")
def delete_manual_upload(upload_id: int, access: Member, db: DB):
    delete_growth_upload(db, upload_id, access.project.id, "manual")
    return Response(status_code=204)


@router.get("/validation/manual/report", response_model=ManualReportOut, responses=PNG,
            summary="Computed traits against manual measurements: R², MAPE, MAE, RMSE, Bland–Altman per trait",
            description="Each manual value pairs with the computed value of its plant and trait nearest in time, "
                        "within `tolerance_days` calendar days. `format=png`: computed against measured per trait "
                        "with the 1:1 line.")
def manual_report(access: Viewer, db: DB,
                  trait: Annotated[list[str] | None, Query(max_length=50, description="trait key(s), repeat; "
                                                           "default every trait measured")] = None,
                  tolerance_days: Annotated[float, Query(ge=0, le=365)] = 1.0, format: FormatParam = "json"):
    from phenomvs.growth.validate import scatter_png, validation_report

    traits = list(trait) if trait else None
    manual = growth_store.manual_observations(db, access.project.id, traits)
    if manual is None:
        raise PhenoMVSError(f"project {access.project.id} has no manual measurements"
                            f"{' of ' + ', '.join(traits) if traits else ''}: upload some to …/validation/manual")
    computed = growth_store.project_observations(db, access.project.id, traits=manual.traits())
    if computed is None:
        raise PhenoMVSError(f"no computed observations of {', '.join(manual.traits())} to compare with")
    report = validation_report(manual, computed, tolerance_days)
    if format == "png":
        return png_response(scatter_png(report), "validation.png")
    return JSONResponse(to_jsonable(report, digits=12))


# ----------------------------------------------------------------- reference clouds


@router.post("/captures/{capture_id}/reference", status_code=201, response_model=ArtifactOut,
             openapi_extra=_CLOUD_BODY, responses=responses(403, 409, 413, 415),
             summary="Upload a reference cloud of a capture (LiDAR, structured light), metres",
             description="One PLY, PCD, LAS/LAZ or text cloud, read in full (a header that does not match the data "
                         "or a cloud with no finite point is refused with 422). Stored as an artifact of kind "
                         "`reference`; the report compares the capture's plant cloud with the latest one.")
async def upload_reference(capture_id: int, request: Request, access: Member, db: DB):
    capture = await run_in_threadpool(get_in_project, db, Capture, capture_id, access.project.id, "capture")
    config, store = settings(request), storage(request)
    idem = idempotency(request, db, access.user.id)
    staging_key, staging = store.staging()
    try:
        received = await streaming.receive(request, staging, max_bytes=config.max_upload_bytes, max_files=1)
        replay = await run_in_threadpool(idem.replay, request_digest(request, f"sha256:{received.sha256}"))
        if replay is not None:
            return replay

        def check_and_store():
            checked = intake.check_cloud_upload(received)
            name = f"{REFERENCE_KIND}/{PurePosixPath(checked.name).name}"
            taken = db.scalar(select(Artifact.id).where(Artifact.capture_id == capture.id, Artifact.job_id.is_(None),
                                                        Artifact.name == name))
            if taken is not None:
                raise Conflict(f"capture {capture.id} already has {name}; upload it under another file name")
            key = f"projects/{capture.project_id}/captures/{capture.id}/{name}"
            stored = store.move_in(key, checked.path)
            row = Artifact(project_id=capture.project_id, capture_id=capture.id, job_id=None, stage=None,
                           kind=REFERENCE_KIND, name=name, path=key, media_type=checked.media_type, size=stored.size,
                           sha256=stored.sha256)
            try:
                db.add(row)
                db.flush()
                answer = created(201, artifact_out(row), idem)
                db.commit()
            except BaseException:
                db.rollback()
                store.delete(key)
                raise
            return answer

        return await run_in_threadpool(check_and_store)
    except BaseException:
        await run_in_threadpool(db.rollback)
        raise
    finally:
        store.delete_prefix(staging_key)


@router.get("/captures/{capture_id}/reference/report", response_model=ReferenceReportOut,
            responses=responses(409),
            summary="The capture's plant cloud against its reference: Hausdorff, Chamfer, F-score at 5 and 10 mm",
            description="The plant cloud is registered onto the reference automatically (FPFH + RANSAC + ICP); "
                        "then the Hausdorff distance of TRAITS.md, the Chamfer distance and the F-score at 5 and "
                        "10 mm. Computed on the first request for a (reference, cloud) pair and cached; "
                        "`refresh=true` computes it again. 409 while the capture has no reference or plant cloud.")
def reference_report(capture_id: int, request: Request, access: Viewer, db: DB,
                     reference_id: Annotated[int | None, Query(description="a reference artifact of the capture "
                                                               "(default the latest)")] = None,
                     refresh: Annotated[bool, Query(description="compute again even if cached")] = False):
    from phenomvs.cloud.io import read_cloud
    from phenomvs.growth.validate import validate_cloud

    capture = get_in_project(db, Capture, capture_id, access.project.id, "capture")
    reference = _latest(db, capture.id, REFERENCE_KIND, reference_id)
    if reference is None:
        if reference_id is not None:
            raise NotFound(f"reference {reference_id} not found in capture {capture.id}")
        raise Conflict(f"capture {capture.id} has no reference cloud: upload one to …/captures/{capture.id}/reference")
    cloud = _latest(db, capture.id, PLANT_CLOUD_KIND)
    if cloud is None:
        raise Conflict(f"capture {capture.id} has no plant cloud yet: run a traits job on it first")
    cached = db.scalar(select(ReferenceValidation).where(ReferenceValidation.reference_artifact_id == reference.id,
                                                         ReferenceValidation.cloud_artifact_id == cloud.id))
    if cached is not None and not refresh:
        return _report(capture.id, reference, cloud, cached.metrics, cached.created_at, True)
    store, cache = storage(request), settings(request).state_dir / "cache"
    metrics = to_jsonable(validate_cloud(read_cloud(store.local_path(reference.path, cache)),
                                         read_cloud(store.local_path(cloud.path, cache))), digits=12)
    now = utcnow()
    if cached is not None:
        cached.metrics, cached.created_at = metrics, now
    else:
        db.add(ReferenceValidation(project_id=access.project.id, capture_id=capture.id,
                                   reference_artifact_id=reference.id, cloud_artifact_id=cloud.id, metrics=metrics,
                                   created_at=now))
    try:
        db.commit()
    except IntegrityError:  # another request cached the same pair meanwhile: its result is as good
        db.rollback()
    return _report(capture.id, reference, cloud, metrics, now, False)


def _latest(db, capture_id: int, kind: str, artifact_id: int | None = None) -> Artifact | None:
    statement = select(Artifact).where(Artifact.capture_id == capture_id, Artifact.kind == kind)
    if artifact_id is not None:
        statement = statement.where(Artifact.id == artifact_id)
    return db.scalar(statement.order_by(Artifact.id.desc()).limit(1))


def _report(capture_id: int, reference: Artifact, cloud: Artifact, metrics: dict, when: datetime,
            cached: bool) -> ReferenceReportOut:
    return ReferenceReportOut(capture_id=capture_id, reference=artifact_out(reference), cloud=artifact_out(cloud),
                              cached=cached, computed_at=as_utc(when), metrics=metrics)
