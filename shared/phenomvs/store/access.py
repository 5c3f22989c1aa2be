"""Project scoping: who may see and change what.

Every object (plant, capture, job, artifact, observation) belongs to one project. A user who is not
a member of a project gets "not found" for it and for everything in it, exactly as for an id that
does not exist, so ids of other projects leak nothing; a member whose role is too low gets
"forbidden". Superusers act as admins of every project.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session, defer

from phenomvs.errors import PhenoMVSError
from phenomvs.store import auth
from phenomvs.store.models import ApiKey, Membership, Project, Role, User

ROLE_RANK = {Role.viewer: 1, Role.member: 2, Role.admin: 3}
T = TypeVar("T")


class NotFound(PhenoMVSError):
    code = "not_found"


class Forbidden(PhenoMVSError):
    code = "forbidden"


class Conflict(PhenoMVSError):
    code = "conflict"


@dataclass(frozen=True)
class ProjectAccess:
    project: Project
    user: User
    role: Role


def user_role(session: Session, user: User, project_id: int) -> Role | None:
    """The role of ``user`` in the project (admin for superusers), None when not a member."""
    if user.is_superuser:
        return Role.admin
    return session.scalar(select(Membership.role).where(Membership.user_id == user.id,
                                                        Membership.project_id == project_id))


def project_access(session: Session, user: User, project_id: int, needed: Role = Role.viewer) -> ProjectAccess:
    """The project and the user's role in it, if at least ``needed``; NotFound for non-members."""
    if user.is_superuser:
        project, role = session.get(Project, project_id, options=[defer(Project.layout)]), Role.admin
    else:  # one round trip for the project and the membership (every project route asks this first)
        found = session.execute(
            select(Project, Membership.role).options(defer(Project.layout)).outerjoin(
                Membership, (Membership.project_id == Project.id) & (Membership.user_id == user.id))
            .where(Project.id == project_id)).first()
        project, role = found if found is not None else (None, None)
    return grant(project, user, role, project_id, needed)


def key_project_access(session: Session, key: str, project_id: int,
                       needed: Role = Role.viewer) -> tuple[ApiKey, ProjectAccess] | None:
    """The API key string ``key`` checked and its user's access to the project, in one round trip.

    None when the key is not a live key (as :func:`~phenomvs.store.auth.authenticate`); NotFound or
    Forbidden as :func:`project_access`. What every project route asks first, so it costs one query, not two.
    """
    parts = auth.parse_key(key)
    if parts is None:
        return None
    prefix, secret = parts
    found = session.execute(
        auth.key_query(prefix).add_columns(Project, Membership.role).options(defer(Project.layout))
        .select_from(ApiKey).outerjoin(Project, Project.id == project_id)
        .outerjoin(Membership, (Membership.project_id == Project.id) & (Membership.user_id == ApiKey.user_id))
    ).first()
    row, project, role = found if found is not None else (None, None, None)
    if auth.check_key(row, secret) is None:
        return None
    return row, grant(project, row.user, Role.admin if row.user.is_superuser else role, project_id, needed)


def grant(project: Project | None, user: User, role: Role | None, project_id: int, needed: Role) -> ProjectAccess:
    """``ProjectAccess`` when the project exists and ``role`` is at least ``needed``; else NotFound (no
    project, or not a member: the two must look alike) or Forbidden (a member whose role is too low)."""
    check_role(project is not None, role, project_id, needed)
    return ProjectAccess(project, user, role)


def check_role(project_found: bool, role: Role | None, project_id: int, needed: Role) -> None:
    """NotFound unless the project was found and the caller has a role in it (the two must look alike to a
    non-member), Forbidden when that role is below ``needed``; :func:`grant` without the objects."""
    if not project_found or role is None:
        raise NotFound(f"project {project_id} not found")
    if ROLE_RANK[role] < ROLE_RANK[needed]:
        raise Forbidden(f"this needs the {needed.value} role in project {project_id}; you are {role.value}")


def get_in_project(session: Session, model: type[T], object_id: int, project_id: int, what: str) -> T:
    """The ``model`` row ``object_id`` if it belongs to the project, else NotFound."""
    row = session.get(model, object_id)
    if row is None or getattr(row, "project_id") != project_id:
        raise NotFound(f"{what} {object_id} not found in project {project_id}")
    return row
