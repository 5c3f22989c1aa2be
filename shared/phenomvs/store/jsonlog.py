"""JSON log lines (one object a line) for the API and the workers, carrying the job id when there is one."""

from __future__ import annotations

import atexit
import json
import logging
import sys
import threading
from collections import deque
from contextlib import suppress
from datetime import datetime, timezone
from typing import TextIO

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


def configure(level: str = "INFO", *, write_in_thread: bool = False) -> None:
    """Send every ``phenomvs`` log record to stderr as JSON.

    ``write_in_thread``: the caller only formats the line, and a thread of its own writes the lines gathered
    every :data:`WRITE_INTERVAL_S`, for an event loop that must not wait on its log's pipe or disk (the API logs
    each request; a write that blocked for 24 ms held every request of the process, seen under the load test).
    Not for a process that forks after this: the child would have the lines without the thread.
    """
    root = logging.getLogger("phenomvs")
    for handler in root.handlers:  # configured before in this process: its writer writes what it has and ends
        handler.close()
    handler = _WrittenInThread(sys.stderr) if write_in_thread else logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


#: How often the writer thread of ``configure(write_in_thread=True)`` writes the lines gathered meanwhile.
WRITE_INTERVAL_S = 0.05


class _WrittenInThread(logging.Handler):
    """Formats a record into its line in the caller's thread (exceptions included, while they are at hand); a
    thread writes the gathered lines to ``stream`` in one write every :data:`WRITE_INTERVAL_S`.

    Gathered rather than queued to a thread woken per line: waking it for each request's line cost the API
    process 0.4-0.7 ms of CPU a status poll (a third more), the thread hand-off and the GIL between them.
    """

    def __init__(self, stream: TextIO) -> None:
        super().__init__()
        self._stream = stream
        # Appended by any thread, emptied by the writer alone. Bounded: a log stream stuck for long costs its
        # oldest lines, not the process's memory (with the plain handler it would stop the process).
        self._lines: deque[str] = deque(maxlen=100_000)
        self._stopped = threading.Event()
        self._writer = threading.Thread(target=self._write_every_interval, name="phenomvs-log-writer", daemon=True)
        self._writer.start()
        atexit.register(self.close)  # what is gathered is written before the process ends

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._lines.append(self.format(record) + "\n")
        except Exception:  # noqa: BLE001 - logging's own contract: report it, never raise into the caller
            self.handleError(record)

    def _write_every_interval(self) -> None:
        while not self._stopped.wait(WRITE_INTERVAL_S):
            self._write_gathered()
        self._write_gathered()

    def _write_gathered(self) -> None:
        lines = []
        while self._lines:
            lines.append(self._lines.popleft())
        if lines:
            with suppress(OSError, ValueError):  # the stream was closed under us: the process is ending
                self._stream.write("".join(lines))
                self._stream.flush()

    def close(self) -> None:
        if not self._stopped.is_set():
            self._stopped.set()
            self._writer.join(timeout=5)
        super().close()
