"""``Idempotency-Key`` on creates: a retried request gets the first answer instead of a second object.

The first successful answer (status, body, Location) is stored with a hash of the request (method,
path, body) in the same transaction as the object it created, so either both exist or neither does.
The same key with the same request replays that answer (header ``Idempotent-Replayed: true``); the
same key with a different request is refused (422), since it is almost certainly a client bug. Keys
are per user. Two requests with one key at the same moment: the second's insert hits the unique
(user, key) constraint and rolls back, answering 409. A create whose object fails right after it is
stored (a job the queue refuses: 503) deletes its record, so that a retry creates it again. Answers are
kept ``ServiceSettings.idempotency_keep_s`` (a day): an older key counts as new, and the API's hourly
sweep deletes the records (``phenomvs.store.retention.expire_idempotency_records``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from fastapi import Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from phenomvs.store.models import IdempotencyRecord, utcnow
from phenomvs.store.times import as_utc
from phenomvs_api.errors import ApiError

HEADER = "Idempotency-Key"


def request_digest(request: Request, body: Any) -> str:
    """SHA-256 over method, path and the body (a JSON-able value, or the raw bytes' digest for uploads)."""
    canonical = body if isinstance(body, str) else json.dumps(jsonable_encoder(body), sort_keys=True)
    text = f"{request.method} {request.url.path}\n{canonical}"
    return hashlib.sha256(text.encode()).hexdigest()


def presented_key(request: Request) -> str | None:
    key = request.headers.get(HEADER)
    if key is None:
        return None
    key = key.strip()
    if not 1 <= len(key) <= 255 or not key.isprintable():
        raise ApiError(400, "bad_request", f"{HEADER} must be 1 to 255 printable characters")
    return key


@dataclass
class Idempotency:
    db: Session
    user_id: int
    key: str | None
    keep_s: float = 24 * 3600.0
    digest: str | None = None

    def replay(self, digest: str) -> JSONResponse | None:
        """The stored answer for this key and request, None when the key is new (or absent)."""
        self.digest = digest
        if self.key is None:
            return None
        record = self.db.scalar(select(IdempotencyRecord).where(IdempotencyRecord.user_id == self.user_id,
                                                                IdempotencyRecord.key == self.key))
        if record is None:
            return None
        if as_utc(record.created_at) < utcnow() - timedelta(seconds=self.keep_s):  # expired, not yet swept
            self.db.delete(record)
            self.db.flush()
            return None
        if record.request_hash != digest:
            raise ApiError(422, "idempotency_key_reused",
                           f"{HEADER} {self.key!r} was used for a different request; use a new key for a new request")
        headers = {"Idempotent-Replayed": "true", **record.response.get("headers", {})}
        return JSONResponse(record.response.get("body"), status_code=record.status_code, headers=headers)

    def forget(self) -> None:
        """Delete the stored answer of this key (in the session: the caller commits), so that a retry runs the
        request again; for an answer that turned out untrue after it was stored (a job the queue refused)."""
        if self.key is None:
            return
        self.db.flush()  # the record may still be pending in this session
        self.db.execute(delete(IdempotencyRecord).where(IdempotencyRecord.user_id == self.user_id,
                                                        IdempotencyRecord.key == self.key))

    def remember(self, status: int, body: Any, headers: dict[str, str] | None = None) -> None:
        """Store the answer (added to the session: the caller's commit stores it with the object)."""
        if self.key is None:
            return
        self.db.add(IdempotencyRecord(user_id=self.user_id, key=self.key, request_hash=self.digest or "",
                                      status_code=status,
                                      response={"body": jsonable_encoder(body), "headers": headers or {}}))


def idempotency(request: Request, db: Session, user_id: int) -> Idempotency:
    return Idempotency(db, user_id, presented_key(request), request.app.state.settings.idempotency_keep_s)


def created(status: int, body: Any, idem: Idempotency, location: str | None = None) -> JSONResponse:
    """Remember and build the answer of a create; the caller commits right after."""
    headers = {"Location": location} if location else {}
    payload = jsonable_encoder(body)
    idem.remember(status, payload, headers)
    return JSONResponse(payload, status_code=status, headers=headers)
