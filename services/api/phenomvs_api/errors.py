"""One error body for every failure: ``{"error": {"code", "message", "detail"}}``, never a traceback.

``code`` is a stable machine-readable word (``not_found``, ``invalid_request``, ``corrupt_image`` ...),
``message`` one line for a person, ``detail`` structured extras (the invalid fields, the limits) or null.
"""

from __future__ import annotations

import errno
import logging
from typing import Any

import psycopg
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from phenomvs.errors import CloudFormatError, EmptyCloudError, PhenoMVSError
from phenomvs.store.access import Conflict, Forbidden, NotFound
from phenomvs.store.storage import StorageError
from phenomvs.store.uploads import UnsupportedMedia, UploadRejected, UploadTooLarge

log = logging.getLogger("phenomvs.api")


class ErrorDetail(BaseModel):
    code: str
    message: str
    detail: Any | None = None


class ErrorBody(BaseModel):
    """The body of every 4xx and 5xx answer."""

    error: ErrorDetail


class ApiError(Exception):
    """An HTTP error raised by a route or dependency."""

    def __init__(self, status: int, code: str, message: str, detail: Any = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status, self.code, self.message, self.detail, self.headers = status, code, message, detail, headers


def error_response(status: int, code: str, message: str, detail: Any = None,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    body = {"error": {"code": code, "message": message, "detail": jsonable_encoder(detail)}}
    return JSONResponse(body, status_code=status, headers=headers)


_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 406: "not_acceptable", 409: "conflict", 411: "length_required",
               413: "too_large", 415: "unsupported_media_type", 416: "range_not_satisfiable",
               422: "invalid_request", 429: "too_many_requests", 503: "unavailable"}

#: Standard error answers, for the OpenAPI description of every route.
_DESCRIPTIONS = {400: "Malformed request", 401: "No API key, or a revoked or unknown one",
                 403: "Your role in the project is too low", 404: "No such object in this project",
                 409: "Conflicts with the current state", 413: "Body or file over a size cap",
                 415: "Unsupported file type", 416: "Range not satisfiable", 422: "Invalid input",
                 503: "A backing service is down"}


def responses(*statuses: int) -> dict[int | str, dict]:
    """``responses=`` for a route: each status with the error body model."""
    return {s: {"model": ErrorBody, "description": _DESCRIPTIONS.get(s, "Error")} for s in statuses}


def phenomvs_status(exc: PhenoMVSError) -> tuple[int, str]:
    """HTTP status and error code of a core error."""
    if isinstance(exc, StorageError):  # the store is down or refuses us: the client's request was fine
        return 503, exc.code
    if isinstance(exc, NotFound):
        return 404, exc.code
    if isinstance(exc, Forbidden):
        return 403, exc.code
    if isinstance(exc, Conflict):
        return 409, exc.code
    if isinstance(exc, UploadTooLarge):
        return 413, exc.code
    if isinstance(exc, UnsupportedMedia):
        return 415, exc.code
    if isinstance(exc, UploadRejected):
        return 422, exc.code
    if isinstance(exc, (CloudFormatError, EmptyCloudError)):
        return 422, "invalid_cloud"
    return 422, getattr(exc, "code", "invalid_input")


#: errno values of a full disk or quota (ENOSPC, EDQUOT) and of a file over the size limit of the process (EFBIG).
_DISK_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
_TOO_DEEP = "the request body is nested too deeply to read (JSON arrays or objects inside each other)"


def _validation_message(errors: list[dict]) -> str:
    if any(e.get("type") == "json_invalid" for e in errors):
        return "the request body is not valid JSON"
    parts = []
    for error in errors[:3]:
        where = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "request"
        parts.append(f"{where}: {error.get('msg', 'invalid')}")
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


def install(app: FastAPI) -> None:
    """Register the exception handlers on ``app``."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return error_response(exc.status, exc.code, exc.message, exc.detail, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{k: v for k, v in e.items() if k in ("loc", "msg", "type")} for e in exc.errors()]
        # A body that is not JSON at all is a malformed request (400); a JSON body with bad fields is 422.
        status = 400 if any(e.get("type") == "json_invalid" for e in errors) else 422
        return error_response(status, "invalid_request", _validation_message(errors), errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and isinstance(exc.__cause__, RecursionError):
            # FastAPI turns any body-parser failure into "There was an error parsing the body"; say which.
            return error_response(400, "too_deep", _TOO_DEEP)
        message = exc.detail if isinstance(exc.detail, str) else "request failed"
        return error_response(exc.status_code, _HTTP_CODES.get(exc.status_code, "error"), message,
                              headers=getattr(exc, "headers", None))

    @app.exception_handler(PhenoMVSError)
    async def _core(request: Request, exc: PhenoMVSError) -> JSONResponse:
        status, code = phenomvs_status(exc)
        return error_response(status, code, str(exc).split("\n", 1)[0])

    @app.exception_handler(RecursionError)
    async def _too_deep(request: Request, exc: RecursionError) -> JSONResponse:
        # json.loads of ``[[[[...]]]]`` 100 000 deep in a route that parses its own upload (readings, yields).
        return error_response(400, "too_deep", _TOO_DEEP)

    @app.exception_handler(IntegrityError)
    async def _integrity(request: Request, exc: IntegrityError) -> JSONResponse:
        log.info("integrity error: %s", " ".join(str(exc.orig).split())[:300])
        return error_response(409, "conflict", "this conflicts with an existing object (a name or code "
                              "already taken, or an object changed meanwhile)")

    # The ORM's errors wrap the driver's (``exc.orig``); the fast reads (phenomvs.store.fastread) raise psycopg's own.
    @app.exception_handler(DataError)
    @app.exception_handler(psycopg.DataError)
    async def _out_of_range(request: Request, exc: DataError | psycopg.DataError) -> JSONResponse:
        # Postgres refuses a value its column cannot hold (an id past 2^31, a text past its length): bad input.
        log.info("data error: %s", " ".join(str(getattr(exc, "orig", exc)).split())[:300])
        return error_response(422, "out_of_range", "a value is out of range (a number too large for an id or "
                              "a count, or a text too long)")

    @app.exception_handler(OperationalError)
    @app.exception_handler(psycopg.OperationalError)
    async def _database_down(request: Request, exc: OperationalError | psycopg.OperationalError) -> JSONResponse:
        log.error("database error: %s", " ".join(str(getattr(exc, "orig", exc)).split())[:300])
        return error_response(503, "unavailable", "the database is unavailable; try again shortly",
                              headers={"Retry-After": "5"})

    @app.exception_handler(OSError)
    async def _storage_full(request: Request, exc: OSError) -> JSONResponse:
        if exc.errno in _DISK_FULL:
            # Uploads land in a staging folder that is removed on any error, so nothing of this one was kept.
            log.error("storage full on %s %s: %s", request.method, request.url.path, exc.strerror)
            return error_response(507, "insufficient_storage", "the server's storage has no space left; nothing "
                                  "of this request was stored; try again later or tell the administrator",
                                  headers={"Retry-After": "60"})
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal_error", "an internal error occurred; it has been logged")

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal_error", "an internal error occurred; it has been logged")
