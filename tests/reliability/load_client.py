"""The load generator of test_load.py, run as a second process on loopback (``python load_client.py URL KEY
SPEC.json``): ``clients`` asyncio clients poll job status and pull plant time series while ``uploads`` photo
sets are uploaded, for ``seconds``; prints one JSON object with counts, errors and latency percentiles (ms)."""

from __future__ import annotations

import asyncio
import io
import json
import random
import sys
import time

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


async def main(url: str, key: str, spec: dict) -> dict:
    headers = {"Authorization": f"Bearer {key}"}
    project, jobs, plants, captures = spec["project"], spec["jobs"], spec["plants"], spec["captures"]
    latencies: dict[str, list[float]] = {"status": [], "series": [], "upload": []}
    errors: list[str] = []
    stop_at = time.monotonic() + spec["seconds"]
    limits = httpx.Limits(max_connections=spec["clients"] + spec["uploads"] + 10, max_keepalive_connections=None)

    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits, timeout=60.0) as http:

        async def timed(kind: str, method: str, path: str, ok: int = 200, **kwargs) -> None:
            started = time.perf_counter()
            try:
                response = await http.request(method, path, **kwargs)
                status = response.status_code
            except httpx.HTTPError as exc:
                errors.append(f"{kind} {path}: {type(exc).__name__} {exc}")
                return
            latencies[kind].append(time.perf_counter() - started)
            if status != ok:
                errors.append(f"{kind} {path}: {status} {response.text[:200]}")

        async def poller(seed: int) -> None:
            rng = random.Random(seed)
            await asyncio.sleep(rng.random() * 0.5)  # clients do not arrive in lockstep
            while time.monotonic() < stop_at:
                if rng.random() < 0.6:
                    await timed("status", "GET", f"/api/v1/projects/{project}/jobs/{rng.choice(jobs)}")
                else:
                    plant = rng.choice(plants)
                    await timed("series", "GET", f"/api/v1/projects/{project}/plants/{plant}/series",
                                params={"trait": "plant_height"})
                await asyncio.sleep(spec["think_s"])

        async def uploader(i: int) -> None:
            files = [("files", (f"upper/{j:02d}.jpg", _photo(100 * i + j))) for j in range(spec["photos_per_set"])]
            await timed("upload", "POST", f"/api/v1/projects/{project}/captures/{captures[i]}/photos", ok=201,
                        files=files)

        started = time.monotonic()
        await asyncio.gather(*(poller(i) for i in range(spec["clients"])), *(uploader(i) for i in range(spec["uploads"])))
        elapsed = time.monotonic() - started
    total = sum(len(v) for v in latencies.values())
    return {"clients": spec["clients"], "uploads": spec["uploads"], "seconds": round(elapsed, 1), "requests": total,
            "throughput_rps": round(total / elapsed, 1), "errors": len(errors), "first_errors": errors[:5],
            **{kind: _percentiles(values) for kind, values in latencies.items()}}


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main(sys.argv[1], sys.argv[2], json.loads(open(sys.argv[3]).read())))))
