"""One JSON log line per request (method, path, status, seconds, request id, and the job id when the path
names a job), so that a job's API calls and its worker's stages can be followed by one id."""

from __future__ import annotations

import logging
import re
import time
import uuid

log = logging.getLogger("phenomvs.api.access")
JOB_PATH = re.compile(r"/jobs/(\d+)")


class AccessLog:
    """Pure ASGI middleware (streams pass through untouched); answers carry ``X-Request-ID``."""

    def __init__(self, app) -> None:  # noqa: ANN001 - an ASGI app
        self.app = app

    async def __call__(self, scope, receive, send):  # noqa: ANN001 - ASGI
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", ()))
        request_id = headers.get(b"x-request-id", b"").decode("latin-1")[:64] or uuid.uuid4().hex
        started = time.perf_counter()
        status = 500

        async def send_with_id(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message = {**message, "headers": [*message.get("headers", ()),
                                                  (b"x-request-id", request_id.encode("latin-1"))]}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            path = scope.get("path", "")
            fields = {"request_id": request_id, "method": scope.get("method"), "path": path, "status": status,
                      "seconds": round(time.perf_counter() - started, 4)}
            job = JOB_PATH.search(path)
            if job:
                fields["job_id"] = int(job.group(1))
            log.info("%s %s %s", scope.get("method"), path, status, extra=fields)
