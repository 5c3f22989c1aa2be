"""The caller, their API keys, and (for superusers) users and any user's keys."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from sqlalchemy import select

from phenomvs.errors import PhenoMVSError
from phenomvs.store import auth
from phenomvs.store.access import Conflict, NotFound
from phenomvs.store.models import ApiKey, Membership, User
from phenomvs_api.deps import DB, CurrentCaller, Paging, Superuser, paginate
from phenomvs_api.errors import responses
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.schemas import KeyCreate, KeyCreated, KeyOut, Me, MembershipOut, Page, UserCreate, UserOut

router = APIRouter(tags=["keys and users"], responses=responses(400, 401, 422))


@router.get("/me", summary="Who the key belongs to, the key itself and the caller's projects", response_model=Me)
def me(who: CurrentCaller, db: DB):
    memberships = db.scalars(select(Membership).where(Membership.user_id == who.user.id)
                             .order_by(Membership.project_id)).all()
    return Me(user=UserOut.model_validate(who.user), key=KeyOut.model_validate(who.key),
              projects=[MembershipOut(project_id=m.project_id, user_id=who.user.id, user_name=who.user.name,
                                      role=m.role) for m in memberships])


@router.get("/keys", summary="List your API keys (never their secrets)", response_model=Page[KeyOut])
def list_keys(who: CurrentCaller, db: DB, page: Paging):
    rows, cursor = paginate(db, select(ApiKey).where(ApiKey.user_id == who.user.id), ApiKey.id, page)
    return Page(items=[KeyOut.model_validate(k) for k in rows], next_cursor=cursor)


@router.post("/keys", status_code=201, summary="Create an API key for yourself (shown once)",
             response_model=KeyCreated)
def create_key(body: KeyCreate, request: Request, who: CurrentCaller, db: DB):
    # No Idempotency-Key replay here: a replay would hand out the secret a second time.
    new = auth.create_key(db, who.user, body.name)
    answer = KeyCreated(**KeyOut.model_validate(new.row).model_dump(), key=new.secret)
    db.commit()
    return answer


@router.delete("/keys/{key_id}", status_code=204, summary="Revoke one of your API keys", responses=responses(404))
def revoke_key(key_id: int, who: CurrentCaller, db: DB):
    key = db.get(ApiKey, key_id)
    if key is None or key.user_id != who.user.id:
        raise NotFound(f"key {key_id} not found")
    auth.revoke(db, key)
    db.commit()
    return Response(status_code=204)


@router.get("/users", summary="List users (superuser)", response_model=Page[UserOut], responses=responses(403))
def list_users(who: Superuser, db: DB, page: Paging):
    rows, cursor = paginate(db, select(User), User.id, page)
    return Page(items=[UserOut.model_validate(u) for u in rows], next_cursor=cursor)


@router.post("/users", status_code=201, summary="Create a user (superuser)", response_model=UserOut,
             responses=responses(403, 409))
def create_user(body: UserCreate, request: Request, who: Superuser, db: DB):
    idem = idempotency(request, db, who.user.id)
    if (replay := idem.replay(request_digest(request, body))) is not None:
        return replay
    try:
        user = auth.create_user(db, body.name, email=body.email, superuser=body.is_superuser)
    except PhenoMVSError as exc:
        raise Conflict(str(exc)) from None
    answer = created(201, UserOut.model_validate(user), idem, f"/api/v1/users/{user.id}")
    db.commit()
    return answer


@router.post("/users/{user_id}/keys", status_code=201, summary="Create an API key for a user (superuser)",
             response_model=KeyCreated, responses=responses(403, 404))
def create_user_key(user_id: int, body: KeyCreate, who: Superuser, db: DB):
    user = db.get(User, user_id)
    if user is None:
        raise NotFound(f"user {user_id} not found")
    new = auth.create_key(db, user, body.name)
    answer = KeyCreated(**KeyOut.model_validate(new.row).model_dump(), key=new.secret)
    db.commit()
    return answer


@router.get("/users/{user_id}/keys", summary="List a user's API keys, revoked ones included (superuser)",
            response_model=Page[KeyOut], responses=responses(403, 404))
def list_user_keys(user_id: int, who: Superuser, db: DB, page: Paging):
    if db.get(User, user_id) is None:
        raise NotFound(f"user {user_id} not found")
    rows, cursor = paginate(db, select(ApiKey).where(ApiKey.user_id == user_id), ApiKey.id, page)
    return Page(items=[KeyOut.model_validate(k) for k in rows], next_cursor=cursor)


@router.delete("/users/{user_id}/keys/{key_id}", status_code=204,
               summary="Revoke any user's API key, e.g. a lost or leaked one (superuser)", responses=responses(403, 404))
def revoke_user_key(user_id: int, key_id: int, who: Superuser, db: DB):
    key = db.get(ApiKey, key_id)
    if key is None or key.user_id != user_id:  # the pair must match: a typo in either revokes nothing
        raise NotFound(f"user {user_id} has no key {key_id}")
    auth.revoke(db, key)
    db.commit()
    return Response(status_code=204)
