"""Upload throughput of a photo set over real HTTP (uvicorn on loopback): the plain multipart upload against the
resumable chunked upload (``phenomvs upload``'s client: init, parts in parallel, commit).

Usage: .venv/bin/python bench/bench_uploads.py [--photos 100] [--width 1600] [--part-mib 8] [--parallel 4]
Both uploads go to fresh captures on the same server (SQLite, local storage in a temporary folder); the photos
are JPEG noise images (noise does not compress, so their size is that of real photos of the same pixel count).
Times include the server's content checks (every image decoded) and storing the files.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import uvicorn
from PIL import Image

from phenomvs.cli.upload import upload_photos
from phenomvs.store import auth, migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.settings import ServiceSettings
from phenomvs_api.app import create_app


def _photos(folder: Path, count: int, width: int) -> int:
    rng = np.random.default_rng(7)
    height = width * 3 // 4
    total = 0
    for i in range(count):
        group = folder / ("upper" if i % 2 else "lower")
        group.mkdir(parents=True, exist_ok=True)
        pixels = (rng.random((height // 2, width // 2, 3)) * 255).astype(np.uint8)
        image = Image.fromarray(pixels).resize((width, height), Image.NEAREST)
        buffer = io.BytesIO()
        image.save(buffer, "JPEG", quality=92)
        (group / f"img_{i:03d}.jpg").write_bytes(buffer.getvalue())
        total += len(buffer.getvalue())
    return total


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--photos", type=int, default=100)
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--part-mib", type=int, default=8)
    parser.add_argument("--parallel", type=int, default=4)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp())
    url = f"sqlite:///{tmp / 'bench.db'}"
    migrate.upgrade(url)
    settings = ServiceSettings(state_dir=tmp, database_url=url, broker_url=f"sqla+sqlite:///{tmp}/broker.db",
                               storage_dir=tmp / "storage")
    with transaction(session_factory(make_engine(url))) as db:
        user = auth.create_user(db, "bench")
        user.is_superuser = True
        key = auth.create_key(db, user).secret
    folder = tmp / "photos"
    size = _photos(folder, args.photos, args.width)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    base = f"http://127.0.0.1:{port}"
    results = {"photos": args.photos, "megabytes": round(size / 1e6, 1), "width": args.width}
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=600) as http:
        project = http.post("/api/v1/projects", json={"name": "bench"}).json()["id"]
        plant = http.post(f"/api/v1/projects/{project}/plants", json={"code": "1-1"}).json()["id"]

        def capture() -> int:
            return http.post(f"/api/v1/projects/{project}/captures", json={
                "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "photos"}).json()["id"]

        files = sorted(p for p in folder.rglob("*.jpg"))
        plain = capture()
        started = time.perf_counter()
        parts = [("files", (p.relative_to(folder).as_posix(), p.read_bytes(), "image/jpeg")) for p in files]
        answer = http.post(f"/api/v1/projects/{project}/captures/{plain}/photos", files=parts)
        assert answer.status_code == 201, answer.text
        results["plain_s"] = round(time.perf_counter() - started, 2)
        chunked = capture()
        started = time.perf_counter()
        stats = upload_photos(http, project, chunked, folder, part_size=args.part_mib << 20, parallel=args.parallel)
        assert stats.result["state"] == "committed"
        results["chunked_s"] = round(time.perf_counter() - started, 2)
        results["chunked_parts"] = stats.parts_total
    for name in ("plain", "chunked"):
        results[f"{name}_MB_per_s"] = round(size / 1e6 / results[f"{name}_s"], 1)
    server.should_exit = True
    thread.join(10)
    shutil.rmtree(tmp, ignore_errors=True)
    json.dump(results, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
