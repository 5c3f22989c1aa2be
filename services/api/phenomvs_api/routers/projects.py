"""Projects: an experiment such as one greenhouse season. Any user may create one and becomes its admin."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from sqlalchemy import select

from phenomvs.store.access import Conflict, NotFound
from phenomvs.store.models import Artifact, Job, JobState, Membership, Project, Role
from phenomvs.store.retention import project_usage
from phenomvs_api.deps import DB, Admin, CurrentCaller, Paging, Superuser, Viewer, paginate, storage
from phenomvs_api.errors import responses
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.schemas import Page, ProjectCreate, ProjectOut, ProjectUpdate, QuotaSet, StorageOut

router = APIRouter(prefix="/projects", tags=["projects"], responses=responses(400, 401, 404, 422))


def project_out(project: Project, role: Role | None) -> ProjectOut:
    return ProjectOut.model_validate(project).model_copy(update={"role": role})


@router.post("", status_code=201, summary="Create a project (you become its admin)", response_model=ProjectOut,
             responses=responses(409))
def create_project(body: ProjectCreate, request: Request, who: CurrentCaller, db: DB):
    idem = idempotency(request, db, who.user.id)
    if (replay := idem.replay(request_digest(request, body))) is not None:
        return replay
    project = Project(name=body.name, description=body.description, layout=_checked_layout(body.layout))
    db.add(project)
    db.flush()
    db.add(Membership(user_id=who.user.id, project_id=project.id, role=Role.admin))
    answer = created(201, project_out(project, Role.admin), idem, f"/api/v1/projects/{project.id}")
    db.commit()
    return answer


@router.get("", summary="List the projects you are a member of (all of them for a superuser)",
            response_model=Page[ProjectOut])
def list_projects(who: CurrentCaller, db: DB, page: Paging):
    if who.user.is_superuser:
        statement = select(Project)
        projects, cursor = paginate(db, statement, Project.id, page)
        return Page(items=[project_out(p, Role.admin) for p in projects], next_cursor=cursor)
    statement = select(Project).join(Membership, Membership.project_id == Project.id).where(
        Membership.user_id == who.user.id)
    projects, cursor = paginate(db, statement, Project.id, page)
    roles = dict(db.execute(select(Membership.project_id, Membership.role).where(
        Membership.user_id == who.user.id, Membership.project_id.in_([p.id for p in projects]))).all())
    return Page(items=[project_out(p, roles.get(p.id)) for p in projects], next_cursor=cursor)


@router.get("/{project_id}", summary="Get a project", response_model=ProjectOut)
def get_project(access: Viewer):
    return project_out(access.project, access.role)


@router.patch("/{project_id}", summary="Change a project's name, description, layout or retention policy",
              response_model=ProjectOut,
              responses=responses(403, 409))
def update_project(body: ProjectUpdate, access: Admin, db: DB):
    project = access.project
    for field, value in body.model_dump(exclude_unset=True).items():
        if field == "name" and value is None:
            continue
        setattr(project, field, _checked_layout(value) if field == "layout" else value)
    db.commit()
    return project_out(project, access.role)


@router.delete("/{project_id}", status_code=204, summary="Delete a project with all its data and files",
               responses=responses(403, 409))
def delete_project(access: Admin, db: DB, request: Request):
    project_id = access.project.id
    busy = db.scalar(select(Job.id).where(Job.project_id == project_id,
                                          Job.state.in_([JobState.queued, JobState.running])).limit(1))
    if busy is not None:
        raise Conflict(f"job {busy} of this project is queued or running: cancel it first")
    paths = list(db.scalars(select(Artifact.path).where(Artifact.project_id == project_id)))
    db.delete(access.project)
    db.commit()
    # Files after the rows: a crash in between leaves orphan files (harmless), never rows without files.
    store = storage(request)
    for path in paths:
        store.delete(path)
    store.delete_prefix(f"projects/{project_id}")
    return Response(status_code=204)


@router.get("/{project_id}/storage", summary="Storage the project uses, its quota and its retention policy",
            response_model=StorageOut)
def get_storage(access: Viewer, db: DB):
    return _storage_out(db, access.project)


@router.put("/{project_id}/quota", summary="Set the project's storage quota (superusers only)",
            response_model=StorageOut, responses=responses(403))
def set_quota(project_id: int, body: QuotaSet, who: Superuser, db: DB):
    project = db.get(Project, project_id)
    if project is None:
        raise NotFound(f"project {project_id} not found")
    project.quota_bytes = body.quota_bytes
    db.commit()
    return _storage_out(db, project)


def _storage_out(db, project: Project) -> StorageOut:
    return StorageOut(**project_usage(db, project.id), quota_bytes=project.quota_bytes,
                      photo_retention_days=project.photo_retention_days,
                      intermediate_retention_days=project.intermediate_retention_days)


def _checked_layout(layout: dict | None) -> dict | None:
    """A greenhouse layout checked by the core (rows, spacing, landmarks), as ``PUT /layout`` stores it."""
    from phenomvs.growth.layout import Layout

    return None if layout is None else Layout.from_dict(layout).as_dict()
