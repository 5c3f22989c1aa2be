"""Health checks, without a key: liveness (/healthz) and readiness (/readyz: database, broker, storage)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text

import phenomvs
from phenomvs_api.schemas import Check, Health, Ready

router = APIRouter(tags=["health"])
log = logging.getLogger("phenomvs.api")


@router.get("/healthz", summary="Liveness: the process answers", response_model=Health)
def healthz():
    return Health(version=getattr(phenomvs, "__version__", "0.1.0"))


def _database(request: Request) -> Check:
    try:
        with request.app.state.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        return Check(ok=True)
    except Exception as exc:  # noqa: BLE001 - any failure means not ready
        return Check(ok=False, detail=" ".join(str(exc).split())[:200])


def _broker(request: Request) -> Check:
    try:
        from phenomvs.store.queue import broker_ok
    except ImportError:
        return Check(ok=True, detail="no queue module: jobs wait in the database")
    try:
        return Check(ok=bool(broker_ok(request.app.state.settings)))
    except Exception as exc:  # noqa: BLE001
        return Check(ok=False, detail=" ".join(str(exc).split())[:200])


def _storage(request: Request) -> Check:
    """The storage accepts writes (a local folder) or its bucket answers (S3), with why not."""
    problem = request.app.state.storage.problem()
    return Check(ok=problem is None, detail=problem)


@router.get("/readyz", summary="Readiness: database, broker and storage answer (503 when one does not)",
            response_model=Ready, responses={503: {"model": Ready, "description": "a dependency is down"}})
def readyz(request: Request):
    checks = {"database": _database(request), "broker": _broker(request),
              "storage": _storage(request)}
    ready = Ready(ok=all(c.ok for c in checks.values()), checks=checks)
    if not ready.ok:
        log.warning("not ready: %s", {k: c.detail or c.ok for k, c in checks.items() if not c.ok})
        return JSONResponse(ready.model_dump(), status_code=503)
    return ready
