"""JSON log lines (one object a line) for the API and the workers, carrying the job id when there is one."""

from __future__ import annotations

import json
import logging
import sys
from datetime import datetime, timezone

#: ``extra=`` fields copied into the line when a record has them.
FIELDS = ("job_id", "stage", "project_id", "request_id", "method", "path", "status", "seconds")


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        line = {
            "time": datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        line.update({key: getattr(record, key) for key in FIELDS if hasattr(record, key)})
        if record.exc_info:
            line["exception"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str)


def configure(level: str = "INFO") -> None:
    """Send every ``phenomvs`` log record to stderr as JSON."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger("phenomvs")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
