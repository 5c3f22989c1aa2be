"""The load generator of test_load.py, run as a second process on loopback (``python load_client.py URL KEY
SPEC.json``): ``clients`` asyncio clients poll job status and pull plant time series while ``uploads`` photo
sets are uploaded, for ``seconds``; prints one JSON object with counts, errors and latency percentiles (ms).

Each polling client holds one keep-alive HTTP/1.1 connection of its own and speaks plain HTTP/1.1 over asyncio
streams. httpx's asynchronous client costs a core for about 120 requests a second, so with it the generator,
not the server, was the bottleneck and its own backlog was what the latencies measured; this client costs a
small fraction of that. The multipart uploads (10 requests) still go through httpx.

Each client waits ``think_s`` times a factor drawn from [1 - ``think_jitter``, 1 + ``think_jitter``] between
a response and its next request. With the same wait for all (jitter 0) the clients lock in phase: every client
held up by one stall comes back in the same instant a wait later, and the next, for the rest of the run, so
one slow second at the start (200 connections opened, the uploads parsed) replays as a burst every second
(measured: 20-28 requests in 50 ms after quiet gaps of 150 ms, 13 s after the start). Dashboards on many
machines do not keep such a phase; load generators draw think times for that reason.
"""

from __future__ import annotations

import asyncio
import gc
import io
import json
import random
import sys
import time
from urllib.parse import urlencode, urlsplit

import httpx
import numpy as np
from PIL import Image


def _photo(seed: int) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, "JPEG", quality=85)
    return buffer.getvalue()


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0}
    array = np.asarray(values) * 1000.0
    return {"n": len(values), "p50_ms": round(float(np.percentile(array, 50)), 1),
            "p90_ms": round(float(np.percentile(array, 90)), 1), "p99_ms": round(float(np.percentile(array, 99)), 1),
            "max_ms": round(float(array.max()), 1)}


class Connection:
    """One keep-alive HTTP/1.1 connection for GET requests (Content-Length or chunked answers)."""

    def __init__(self, host: str, port: int, headers: dict[str, str]) -> None:
        self.host, self.port = host, port
        self.header_lines = "".join(f"{name}: {value}\r\n" for name, value in headers.items())
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def get(self, path: str) -> tuple[int, bytes]:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        self.writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}\r\n{self.header_lines}\r\n".encode("latin-1"))
        await self.writer.drain()
        head = await self.reader.readuntil(b"\r\n\r\n")
        status_line, *header_lines = head.decode("latin-1").split("\r\n")
        status = int(status_line.split(" ", 2)[1])
        headers = {}
        for line in header_lines:
            if line:
                name, _, value = line.partition(":")
                headers[name.strip().lower()] = value.strip()
        if headers.get("transfer-encoding", "").lower() == "chunked":
            body = bytearray()
            while size := int((await self.reader.readuntil(b"\r\n")).strip().split(b";")[0], 16):
                body += await self.reader.readexactly(size + 2)
                del body[-2:]
            await self.reader.readuntil(b"\r\n")
        else:
            body = await self.reader.readexactly(int(headers.get("content-length", "0")))
        if headers.get("connection", "").lower() == "close":
            await self.close()
        return status, bytes(body)

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = self.reader = None


async def main(url: str, key: str, spec: dict) -> dict:
    headers = {"Authorization": f"Bearer {key}"}
    project, jobs, plants, captures = spec["project"], spec["jobs"], spec["plants"], spec["captures"]
    latencies: dict[str, list[float]] = {"status": [], "series": [], "upload": []}
    began: dict[str, list[float]] = {kind: [] for kind in latencies}  # perf_counter() at each request's start
    errors: list[str] = []
    jitter = spec.get("think_jitter", 0.0)
    stop_at = time.monotonic() + spec["seconds"]
    target = urlsplit(url)

    def record(kind: str, path: str, started: float, status: int | None, ok: int, text: str | Exception) -> None:
        if status is None:
            errors.append(f"{kind} {path}: {type(text).__name__} {text}")
            return
        latencies[kind].append(time.perf_counter() - started)
        began[kind].append(started)
        if status != ok:
            errors.append(f"{kind} {path}: {status} {str(text)[:200]}")

    async def poller(seed: int) -> None:
        rng = random.Random(seed)
        connection = Connection(target.hostname, target.port, headers)
        await asyncio.sleep(rng.random() * max(0.5, spec["think_s"]))  # clients do not arrive in lockstep
        try:
            while time.monotonic() < stop_at:
                if rng.random() < 0.6:
                    kind, path = "status", f"/api/v1/projects/{project}/jobs/{rng.choice(jobs)}"
                else:
                    kind = "series"
                    path = (f"/api/v1/projects/{project}/plants/{rng.choice(plants)}/series?"
                            + urlencode({"trait": "plant_height"}))
                started = time.perf_counter()
                try:
                    status, body = await connection.get(path)
                except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
                    await connection.close()
                    record(kind, path, started, None, 200, exc)
                else:
                    record(kind, path, started, status, 200, body.decode("utf-8", "replace"))
                await asyncio.sleep(spec["think_s"] * rng.uniform(1 - jitter, 1 + jitter))
        finally:
            await connection.close()

    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60.0) as http:

        # The photos are made before the clock starts: encoding 50 JPEGs is the generator's own work, and done on
        # this loop in the first instant of the run it would delay the clients' first polls and be timed as theirs.
        photo_sets = [[("files", (f"upper/{j:02d}.jpg", _photo(100 * i + j))) for j in range(spec["photos_per_set"])]
                      for i in range(spec["uploads"])]

        async def uploader(i: int) -> None:
            files = photo_sets[i]
            path = f"/api/v1/projects/{project}/captures/{captures[i]}/photos"
            started = time.perf_counter()
            try:
                response = await http.post(path, files=files)
            except httpx.HTTPError as exc:
                record("upload", path, started, None, 201, exc)
            else:
                record("upload", path, started, response.status_code, 201, response.text)

        # Like timeit, keep this process's garbage collector off the clock: everything made so far (the libraries,
        # the photos, the clients' state) is frozen, so a collection of the oldest generation does not pause the
        # clients in the middle of the run and add its pause to whichever requests are in flight.
        gc.collect()
        gc.freeze()
        started = time.monotonic()
        await asyncio.gather(*(poller(i) for i in range(spec["clients"])), *(uploader(i) for i in range(spec["uploads"])))
        elapsed = time.monotonic() - started
    if spec.get("trace"):  # every request: its kind, the wall-clock time it started, its latency in ms
        to_wall = time.time() - time.perf_counter()
        with open(spec["trace"], "w") as trace:
            trace.writelines(f"{kind} {to_wall + b:.4f} {t * 1000:.2f}\n"
                             for kind in latencies for b, t in zip(began[kind], latencies[kind]))
    total = sum(len(v) for v in latencies.values())
    # The polls that started once every upload had been answered: the upload burst of the first seconds (10
    # multipart bodies parsed and checked by the API) apart from the steady state of a polled service.
    uploads_done = max((b + t for b, t in zip(began["upload"], latencies["upload"])), default=0.0)
    after = {f"{kind}_after_uploads": _percentiles([t for b, t in zip(began[kind], latencies[kind]) if b > uploads_done])
             for kind in ("status", "series")}
    return {"clients": spec["clients"], "uploads": spec["uploads"], "seconds": round(elapsed, 1), "requests": total,
            "throughput_rps": round(total / elapsed, 1), "errors": len(errors), "first_errors": errors[:5],
            **{kind: _percentiles(values) for kind, values in latencies.items()}, **after}


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main(sys.argv[1], sys.argv[2], json.loads(open(sys.argv[3]).read())))))
