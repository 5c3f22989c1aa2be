"""Dependencies of the routes: the database session, the caller (from an API key), project roles, pages."""

from __future__ import annotations

import asyncio
import base64
import binascii
import weakref
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Annotated, TypeVar

from fastapi import Depends, Query, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import Select
from sqlalchemy.orm import Session, sessionmaker

from phenomvs.store import auth
from phenomvs.store.access import ProjectAccess, key_project_access, project_access
from phenomvs.store.db import API_DB_CONCURRENCY
from phenomvs.store.fastread import ConnectionPool
from phenomvs.store.models import ApiKey, Role, User
from phenomvs.store.settings import ServiceSettings
from phenomvs.store.storage import Storage
from phenomvs_api.errors import ApiError

T = TypeVar("T")


def settings(request: Request) -> ServiceSettings:
    return request.app.state.settings


def fast_reads(request: Request) -> ConnectionPool | None:
    """The pool of :mod:`phenomvs.store.fastread` (PostgreSQL only), else None."""
    return getattr(request.app.state, "fast_reads", None)


def storage(request: Request) -> Storage:
    return request.app.state.storage


def db_gate(request: Request) -> asyncio.Semaphore:
    """The app's session gate on the running event loop (a test may drive one app from several loops)."""
    gates = getattr(request.app.state, "db_gates", None)
    if gates is None:
        gates = request.app.state.db_gates = weakref.WeakKeyDictionary()
    loop = asyncio.get_running_loop()
    if loop not in gates:
        gates[loop] = asyncio.Semaphore(API_DB_CONCURRENCY)
    return gates[loop]


@asynccontextmanager
async def gated_session(request: Request) -> AsyncIterator[Session]:
    """A session held under the app's gate: at most :data:`~phenomvs.store.db.API_DB_CONCURRENCY` at once.

    The session is closed on the event loop, not in a worker thread. Use it directly (not through
    :data:`DB`) where a route must not hold a session the whole request, as the uploads while a body streams.
    """
    async with db_gate(request):
        factory: sessionmaker[Session] = request.app.state.sessions
        db = factory()
        try:
            yield db
        finally:
            db.close()


async def session(request: Request) -> AsyncIterator[Session]:
    """A session per request; routes commit what they change, anything else is rolled back.

    Async on purpose, and gated (:func:`gated_session`): the requests past the gate wait on the event loop.
    A sync generator here deadlocked under 200 concurrent clients: every thread waited for a pooled
    connection held by a request that itself waited for a thread to run its clean-up (see docs/reliability.md).
    """
    async with gated_session(request) as db:
        yield db


DB = Annotated[Session, Depends(session)]


def _presented_key(request: Request) -> str | None:
    header = request.headers.get("authorization")
    if header:
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not value.strip():
            raise ApiError(401, "unauthorized", "the Authorization header must read 'Bearer <API key>'",
                           headers={"WWW-Authenticate": "Bearer"})
        return value.strip()
    return request.headers.get("x-api-key")


@dataclass(frozen=True)
class Caller:
    user: User
    key: ApiKey


def unknown_key() -> ApiError:
    return ApiError(401, "unauthorized", "the API key is unknown or revoked",
                    headers={"WWW-Authenticate": 'Bearer error="invalid_token"'})


def required_key(request: Request) -> str:
    presented = _presented_key(request)
    if not presented:
        raise ApiError(401, "unauthorized", "an API key is needed: send 'Authorization: Bearer <key>'",
                       headers={"WWW-Authenticate": "Bearer"})
    return presented


def _remember(request: Request, db: Session, key: ApiKey) -> Caller:
    if db.dirty:  # last_used_at moved on
        db.commit()
    request.state.user_id = key.user_id
    request.state.caller = Caller(key.user, key)
    return request.state.caller


def caller(request: Request, db: DB) -> Caller:
    """The user whose API key the request carries (``Authorization: Bearer <key>`` or ``X-API-Key``); else 401.

    Looked up once a request: a route that asks for the caller and a project role gets the caller that
    the role's check found.
    """
    known = getattr(request.state, "caller", None)
    if known is not None:
        return known
    key = auth.authenticate(db, required_key(request))
    if key is None:
        raise unknown_key()
    return _remember(request, db, key)


def caller_access(request: Request, db: Session, project_id: int, needed: Role) -> ProjectAccess:
    """The caller's access to the project (at least ``needed``): the key and the role in one query."""
    known = getattr(request.state, "caller", None)
    if known is not None:
        return project_access(db, known.user, project_id, needed)
    found = key_project_access(db, required_key(request), project_id, needed)
    if found is None:
        raise unknown_key()
    key, access = found
    _remember(request, db, key)
    return access


CurrentCaller = Annotated[Caller, Depends(caller)]


def superuser(who: CurrentCaller) -> Caller:
    if not who.user.is_superuser:
        raise ApiError(403, "forbidden", "this needs a superuser key")
    return who


Superuser = Annotated[Caller, Depends(superuser)]


def _role(needed: Role):
    async def dependency(request: Request, project_id: int, db: DB) -> ProjectAccess:
        # The key and the role in one trip to a worker thread, not one each: under load a thread hop
        # costs as much as a query (every project route, a job-status poll above all, starts here).
        return await run_in_threadpool(caller_access, request, db, project_id, needed)

    dependency.__name__ = f"require_{needed.value}"
    dependency.needed_role = needed  # read by the authorization test and the docs
    return dependency


require_viewer = _role(Role.viewer)
require_member = _role(Role.member)
require_admin = _role(Role.admin)
Viewer = Annotated[ProjectAccess, Depends(require_viewer)]
Member = Annotated[ProjectAccess, Depends(require_member)]
Admin = Annotated[ProjectAccess, Depends(require_admin)]


async def member_access(request: Request, project_id: int) -> ProjectAccess:
    """What ``Member`` checks, in a session of its own that is closed at once (the objects stay readable)."""
    async with gated_session(request) as db:
        return await run_in_threadpool(caller_access, request, db, project_id, Role.member)


async def in_one_trip(request: Request, project_id: int, needed: Role,
                      work: Callable[[Session, ProjectAccess], T]) -> T:
    """``work(session, access)`` after the caller's role check, both in one worker-thread trip, the session
    closed in that trip too (its rollback is a round trip the event loop need not wait for).

    For the hottest read routes: a route with ``Viewer`` and a sync body makes two trips, and a third when
    FastAPI validates its response model; under 200 polling clients each trip costs as much as a query.
    ``work`` must not keep the session (no streaming from it) and should return the response's body.
    """
    async with gated_session(request) as db:
        def run() -> T:
            result = work(db, caller_access(request, db, project_id, needed))
            db.close()
            return result

        return await run_in_threadpool(run)


async def fast_read(request: Request, read: Callable[..., Awaitable[T | None]], *args) -> T:
    """``await read(pool, key, *args)`` of :mod:`phenomvs.store.fastread`, on the event loop (its statements'
    waits are awaited), under the same gate as the sessions; its None (no live key) is the 401 of an unknown key."""
    async with db_gate(request):
        result = await read(fast_reads(request), required_key(request), *args)
    if result is None:
        raise unknown_key()
    return result


# ----------------------------------------------------------------- pagination

@dataclass(frozen=True)
class PageParams:
    limit: int
    cursor: str | None


def page_params(limit: Annotated[int, Query(ge=1, le=1000, description="items per page")] = 100,
                cursor: Annotated[str | None, Query(max_length=64, description="next_cursor of the previous page")]
                = None) -> PageParams:
    return PageParams(limit, cursor)


Paging = Annotated[PageParams, Depends(page_params)]


def _decode_cursor(cursor: str) -> int:
    try:
        value = int(base64.urlsafe_b64decode(cursor.encode() + b"=" * (-len(cursor) % 4)).decode())
    except (ValueError, binascii.Error, UnicodeDecodeError):
        raise ApiError(400, "bad_request", "invalid cursor: pass the next_cursor of the previous page") from None
    return value


def _encode_cursor(value: int) -> str:
    return base64.urlsafe_b64encode(str(value).encode()).decode().rstrip("=")


def paginate(db: Session, statement: Select, id_column, page: PageParams, *, newest_first: bool = False) -> tuple[list, str | None]:
    """Keyset pagination on an integer id: stable while rows are added, O(limit) per page."""
    if page.cursor:
        after = _decode_cursor(page.cursor)
        statement = statement.where(id_column < after if newest_first else id_column > after)
    statement = statement.order_by(id_column.desc() if newest_first else id_column).limit(page.limit + 1)
    rows = list(db.scalars(statement))
    more = len(rows) > page.limit
    rows = rows[:page.limit]
    return rows, (_encode_cursor(rows[-1].id) if more and rows else None)
