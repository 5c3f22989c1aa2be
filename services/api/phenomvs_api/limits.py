"""A cap on the bodies the framework parses in memory: JSON and URL-encoded forms (1 MiB is plenty).

Uploads (multipart, zip, CSV, octet-stream ...) go to routes that read the stream themselves and
enforce their own, larger cap as it streams (:mod:`phenomvs_api.streaming`). A capped body is refused
with 413 when ``Content-Length`` says it is too large, and, for a body without a length, as soon as
the bytes read pass the cap, before a parser sees them.
"""

from __future__ import annotations

import json

PARSED_TYPES = (b"application/json", b"application/x-www-form-urlencoded", b"")
MAX_JSON_BODY = 1 << 20
#: Routes that take uploads (JSON included: a season of sensor readings) and cap them themselves, as they stream.
STREAMED_UPLOADS = ("/environment/readings", "/yields", "/validation/manual", "/reference")


class _TooLarge(Exception):
    pass


def _413(limit: int) -> tuple[dict, dict]:
    body = json.dumps({"error": {"code": "too_large", "message": f"the request body is larger than {limit} bytes",
                                 "detail": {"limit": limit}}}).encode()
    start = {"type": "http.response.start", "status": 413,
             "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                         (b"connection", b"close")]}
    return start, {"type": "http.response.body", "body": body}


class BodyLimit:
    """Pure ASGI middleware (no buffering of its own)."""

    def __init__(self, app, limit: int = MAX_JSON_BODY) -> None:  # noqa: ANN001 - an ASGI app
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):  # noqa: ANN001 - ASGI
        headers = dict(scope.get("headers", ())) if scope["type"] == "http" else {}
        content_type = headers.get(b"content-type", b"").split(b";", 1)[0].strip().lower()
        if (scope["type"] != "http" or not (content_type in PARSED_TYPES or content_type.endswith(b"+json"))
                or (scope.get("method") == "POST" and scope.get("path", "").endswith(STREAMED_UPLOADS))):
            await self.app(scope, receive, send)
            return
        for name, value in headers.items():
            if name == b"content-length" and value.isdigit() and int(value) > self.limit:
                for message in _413(self.limit):
                    await send(message)
                return
        seen = 0
        started = False

        async def counted_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge
            return message

        async def tracked_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except _TooLarge:
            if not started:
                for message in _413(self.limit):
                    await send(message)
