"""Project memberships: viewers read, members upload and run jobs, admins manage members and settings."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy import func, select

from phenomvs.store.access import Conflict, NotFound
from phenomvs.store.models import Membership, Role, User
from phenomvs_api.deps import DB, Admin, Paging, Viewer, paginate
from phenomvs_api.errors import responses
from phenomvs_api.schemas import MemberSet, MembershipOut, Page

router = APIRouter(prefix="/projects/{project_id}/members", tags=["members"], responses=responses(400, 401, 404, 422))


def member_out(membership: Membership, user: User) -> MembershipOut:
    return MembershipOut(project_id=membership.project_id, user_id=user.id, user_name=user.name, role=membership.role)


@router.get("", summary="List the project's members", response_model=Page[MembershipOut])
def list_members(access: Viewer, db: DB, page: Paging):
    statement = select(Membership).where(Membership.project_id == access.project.id)
    rows, cursor = paginate(db, statement, Membership.id, page)
    return Page(items=[member_out(m, m.user) for m in rows], next_cursor=cursor)


@router.put("/{user_id}", summary="Add a user to the project or change their role", response_model=MembershipOut,
            responses=responses(403, 409))
def set_member(user_id: int, body: MemberSet, access: Admin, db: DB):
    user = db.get(User, user_id)
    if user is None:
        raise NotFound(f"user {user_id} not found")
    membership = db.scalar(select(Membership).where(Membership.project_id == access.project.id,
                                                    Membership.user_id == user_id))
    if membership is None:
        membership = Membership(project_id=access.project.id, user_id=user_id, role=body.role)
        db.add(membership)
    elif membership.role == Role.admin and body.role != Role.admin:
        _keep_an_admin(db, access.project.id)
        membership.role = body.role
    else:
        membership.role = body.role
    db.commit()
    return member_out(membership, user)


@router.delete("/{user_id}", status_code=204, summary="Remove a user from the project", responses=responses(403, 409))
def remove_member(user_id: int, access: Admin, db: DB):
    membership = db.scalar(select(Membership).where(Membership.project_id == access.project.id,
                                                    Membership.user_id == user_id))
    if membership is None:
        raise NotFound(f"user {user_id} is not a member of project {access.project.id}")
    if membership.role == Role.admin:
        _keep_an_admin(db, access.project.id)
    db.delete(membership)
    db.commit()
    return Response(status_code=204)


def _keep_an_admin(db, project_id: int) -> None:
    admins = db.scalar(select(func.count()).select_from(Membership).where(
        Membership.project_id == project_id, Membership.role == Role.admin))
    if admins <= 1:
        raise Conflict("a project keeps at least one admin: make someone else admin first")
