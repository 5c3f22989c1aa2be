"""Plants: one plant followed through its life, e.g. code "10-53" at row 10, column 53."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from sqlalchemy import select

from phenomvs.store.access import Conflict, get_in_project
from phenomvs.store.models import Capture, Job, JobState, Plant
from phenomvs_api.deps import DB, Member, Paging, Viewer, paginate
from phenomvs_api.errors import responses
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.routers.captures import artifact_paths, delete_files
from phenomvs_api.schemas import Page, PlantCreate, PlantOut, PlantUpdate

router = APIRouter(prefix="/projects/{project_id}/plants", tags=["plants"], responses=responses(400, 401, 404, 422))
MAX_METADATA_BYTES = 16_384


def _check_metadata(metadata: dict | None) -> None:
    import json

    from phenomvs.errors import PhenoMVSError

    if metadata is not None and len(json.dumps(metadata)) > MAX_METADATA_BYTES:
        raise PhenoMVSError(f"metadata is larger than {MAX_METADATA_BYTES} bytes as JSON")


@router.post("", status_code=201, summary="Add a plant", response_model=PlantOut, responses=responses(403, 409))
def create_plant(body: PlantCreate, request: Request, access: Member, db: DB):
    idem = idempotency(request, db, access.user.id)
    if (replay := idem.replay(request_digest(request, body))) is not None:
        return replay
    _check_metadata(body.metadata)
    project_id = access.project.id
    if db.scalar(select(Plant.id).where(Plant.project_id == project_id, Plant.code == body.code)) is not None:
        raise Conflict(f"project {project_id} already has a plant with code {body.code!r}")
    plant = Plant(project_id=project_id, code=body.code, row=body.row, column=body.column, species=body.species,
                  cultivar=body.cultivar, metadata_=body.metadata)
    db.add(plant)
    db.flush()
    answer = created(201, PlantOut.model_validate(plant), idem, f"/api/v1/projects/{project_id}/plants/{plant.id}")
    db.commit()
    return answer


@router.get("", summary="List plants", response_model=Page[PlantOut])
def list_plants(access: Viewer, db: DB, page: Paging,
                code: Annotated[str | None, Query(max_length=64, description="exact plant code")] = None,
                row: Annotated[int | None, Query(description="greenhouse row")] = None):
    statement = select(Plant).where(Plant.project_id == access.project.id)
    if code is not None:
        statement = statement.where(Plant.code == code)
    if row is not None:
        statement = statement.where(Plant.row == row)
    plants, cursor = paginate(db, statement, Plant.id, page)
    return Page(items=[PlantOut.model_validate(p) for p in plants], next_cursor=cursor)


@router.get("/{plant_id}", summary="Get a plant", response_model=PlantOut)
def get_plant(plant_id: int, access: Viewer, db: DB):
    return PlantOut.model_validate(get_in_project(db, Plant, plant_id, access.project.id, "plant"))


@router.patch("/{plant_id}", summary="Change a plant", response_model=PlantOut, responses=responses(403, 409))
def update_plant(plant_id: int, body: PlantUpdate, access: Member, db: DB):
    plant = get_in_project(db, Plant, plant_id, access.project.id, "plant")
    changes = body.model_dump(exclude_unset=True)
    if "metadata" in changes:
        _check_metadata(changes["metadata"])
        plant.metadata_ = changes.pop("metadata")
    if changes.get("code") is None:
        changes.pop("code", None)
    for field, value in changes.items():
        setattr(plant, field, value)
    db.commit()
    return PlantOut.model_validate(plant)


@router.delete("/{plant_id}", status_code=204, summary="Delete a plant with its captures, jobs and observations",
               responses=responses(403, 409))
def delete_plant(plant_id: int, access: Member, db: DB, request: Request):
    plant = get_in_project(db, Plant, plant_id, access.project.id, "plant")
    capture_ids = list(db.scalars(select(Capture.id).where(Capture.plant_id == plant.id)))
    busy = db.scalar(select(Job.id).where(Job.capture_id.in_(capture_ids),
                                          Job.state.in_([JobState.queued, JobState.running])).limit(1))
    if busy is not None:
        raise Conflict(f"job {busy} of this plant is queued or running: cancel it first")
    paths = artifact_paths(db, capture_ids)
    db.delete(plant)
    db.commit()
    delete_files(request, access.project.id, capture_ids, paths)
    return Response(status_code=204)
