"""The services' JSON log lines (phenomvs.store.jsonlog): one object a line with the record's fields, and for the
API's event loop written by a thread of its own, so that a log stream that blocks does not block the caller."""

from __future__ import annotations

import io
import json
import logging
import threading
import time

import pytest

from phenomvs.store import jsonlog


class BlockedStream(io.StringIO):
    """A stream whose writes wait until ``opened`` is set, as a full pipe or a stalled disk would."""

    def __init__(self) -> None:
        super().__init__()
        self.opened = threading.Event()

    def write(self, text: str) -> int:
        self.opened.wait(timeout=10)
        return super().write(text)


@pytest.fixture
def phenomvs_logger(monkeypatch):
    root = logging.getLogger("phenomvs")
    saved = root.handlers[:], root.level, root.propagate
    yield root
    for handler in root.handlers:
        handler.close()
    root.handlers[:], root.level, root.propagate = saved[0], saved[1], saved[2]


def lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines()]


@pytest.mark.parametrize("write_in_thread", [False, True])
def test_a_record_is_one_json_line_with_its_fields_and_exception(phenomvs_logger, monkeypatch, write_in_thread):
    stream = io.StringIO()
    monkeypatch.setattr("sys.stderr", stream)
    jsonlog.configure(write_in_thread=write_in_thread)
    log = logging.getLogger("phenomvs.api.access")
    log.info("GET %s %s", "/x", 200, extra={"path": "/x", "status": 200, "seconds": 0.0012, "job_id": 7})
    try:
        raise ValueError("broken")
    except ValueError:
        log.exception("failed")
    for handler in phenomvs_logger.handlers:
        handler.close()  # the writer thread, if any, writes what is queued first
    first, second = lines(stream.getvalue())
    assert first["message"] == "GET /x 200" and first["logger"] == "phenomvs.api.access"
    assert (first["path"], first["status"], first["seconds"], first["job_id"]) == ("/x", 200, 0.0012, 7)
    assert second["level"] == "error" and "ValueError: broken" in second["exception"]


def test_with_its_writer_thread_a_blocked_stream_does_not_block_the_caller(phenomvs_logger, monkeypatch):
    stream = BlockedStream()
    monkeypatch.setattr("sys.stderr", stream)
    jsonlog.configure(write_in_thread=True)
    log = logging.getLogger("phenomvs.api.access")
    started = time.perf_counter()
    for i in range(100):
        log.info("request %d", i)
    assert time.perf_counter() - started < 1.0  # the writes wait up to 10 s each: none was waited for here
    assert stream.getvalue() == ""
    stream.opened.set()
    for handler in phenomvs_logger.handlers:
        handler.close()
    assert [line["message"] for line in lines(stream.getvalue())] == [f"request {i}" for i in range(100)]
