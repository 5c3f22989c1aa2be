"""``phenomvs upload PHOTO_DIR``: send a photo set to the service in parts, resumably.

The client declares the files (name, size, SHA-256), sends the parts the server does not have yet (in
parallel, each retried with exponential backoff on connection errors, 429 and 5xx), then commits. Run
the same command again after an interruption: the server recognises the same file list and answers
which parts it holds, so only the rest is sent. A file's group is its folder under PHOTO_DIR
(``upper/img_001.jpg``).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from phenomvs.errors import PhenoMVSError

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
RETRY_STATUSES = {429, 500, 502, 503, 504}


@dataclass
class LocalFile:
    name: str  # relative POSIX path under the photo folder
    path: Path
    size: int
    sha256: str


@dataclass
class UploadStats:
    upload_id: int = 0
    parts_total: int = 0
    parts_sent: int = 0
    parts_already_there: int = 0
    bytes_sent: int = 0
    retries: int = 0
    result: dict = field(default_factory=dict)


def photo_files(folder: Path) -> list[LocalFile]:
    """Every photo under ``folder`` (by suffix; the server checks the content), in name order."""
    if not folder.is_dir():
        raise PhenoMVSError(f"{folder} is not a folder of photos")
    files = []
    for path in sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES):
        digest = hashlib.sha256()
        with open(path, "rb") as handle:
            while chunk := handle.read(1 << 20):
                digest.update(chunk)
        files.append(LocalFile(path.relative_to(folder).as_posix(), path, path.stat().st_size, digest.hexdigest()))
    if not files:
        raise PhenoMVSError(f"no photos (.jpg, .png, .tif) under {folder}")
    return files


class Progress:
    """A one-line progress bar on a terminal (stderr); silent otherwise."""

    def __init__(self, total: int, stream=None) -> None:
        self.total, self.done, self.stream = max(total, 1), 0, stream or sys.stderr
        self.live = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.started = time.monotonic()
        self.lock = threading.Lock()

    def add(self, n: int) -> None:
        with self.lock:
            self.done += n
            if self.live:
                share = self.done / self.total
                rate = self.done / max(time.monotonic() - self.started, 1e-6) / 1e6
                bar = "#" * int(share * 30)
                self.stream.write(f"\r[{bar:<30}] {share:6.1%} {self.done / 1e6:8.1f}/{self.total / 1e6:.1f} MB "
                                  f"{rate:6.1f} MB/s")
                self.stream.flush()

    def close(self) -> None:
        if self.live:
            self.stream.write("\n")


def _request(http, method: str, url: str, *, retries: int, backoff_s: float, stats: UploadStats, **kwargs):
    """One call, retried with exponential backoff on connection errors and 429/5xx; other 4xx raise at once."""
    import httpx

    for attempt in range(retries + 1):
        try:
            response = http.request(method, url, **kwargs)
        except httpx.TransportError as exc:
            if attempt == retries:
                raise PhenoMVSError(f"{method} {url}: {exc.__class__.__name__} after {retries + 1} tries") from None
        else:
            if response.status_code not in RETRY_STATUSES:
                if response.status_code >= 400:
                    try:
                        message = response.json()["error"]["message"]
                    except (ValueError, KeyError, TypeError):
                        message = response.text[:200]
                    raise PhenoMVSError(f"{method} {url}: {response.status_code} {message}")
                return response
            if attempt == retries:
                raise PhenoMVSError(f"{method} {url}: {response.status_code} after {retries + 1} tries")
        stats.retries += 1
        time.sleep(backoff_s * 2 ** attempt)
    raise AssertionError("unreachable")


def upload_photos(http, project_id: int, capture_id: int, folder: Path, *, part_size: int = 8 << 20,
                  parallel: int = 4, retries: int = 5, backoff_s: float = 0.5, progress: Progress | None = None,
                  stop_after_parts: int | None = None) -> UploadStats:
    """Upload the photos of ``folder`` into the capture through ``http`` (an ``httpx.Client`` with the API's
    base URL and key); resumes an interrupted upload of the same files. ``stop_after_parts`` stops after
    sending that many parts without committing (a deliberate interruption, for tests and trials)."""
    files = photo_files(folder)
    stats = UploadStats()
    base = f"/api/v1/projects/{project_id}"
    answer = _request(http, "POST", f"{base}/captures/{capture_id}/uploads", retries=retries, backoff_s=backoff_s,
                      stats=stats, json={"files": [{"name": f.name, "size": f.size, "sha256": f.sha256} for f in files],
                                         "part_size": part_size}).json()
    stats.upload_id = upload_id = answer["id"]
    part_size = answer["part_size"]
    todo = []
    for declared, local in zip(answer["files"], files):
        have = set(declared["received"])
        stats.parts_total += declared["parts"]
        stats.parts_already_there += len(have)
        todo += [(declared["index"], n, local) for n in range(1, declared["parts"] + 1) if n not in have]
    if stop_after_parts is not None:
        todo = todo[:stop_after_parts]
    progress = progress or Progress(sum(f.size for f in files), stream=None)
    progress.add(answer["received_bytes"])
    lock = threading.Lock()

    def send(item) -> None:
        index, number, local = item
        with open(local.path, "rb") as handle:
            handle.seek((number - 1) * part_size)
            data = handle.read(part_size)
        _request(http, "PUT", f"{base}/uploads/{upload_id}/files/{index}/parts/{number}", retries=retries,
                 backoff_s=backoff_s, stats=stats, content=data,
                 headers={"Content-Type": "application/octet-stream"})
        with lock:
            stats.parts_sent += 1
            stats.bytes_sent += len(data)
        progress.add(len(data))

    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        list(pool.map(send, todo))
    if stop_after_parts is not None:
        return stats
    stats.result = _request(http, "POST", f"{base}/uploads/{upload_id}/commit", retries=retries,
                            backoff_s=backoff_s, stats=stats).json()
    progress.close()
    return stats


def register(commands) -> None:
    upload = commands.add_parser("upload", help="send a photo set to the service (resumable, in parts)",
                                 description=__doc__.split("\n\n")[1])
    upload.add_argument("folder", type=Path, metavar="PHOTO_DIR", help="folder of photos (subfolders are groups)")
    upload.add_argument("--api", required=True, metavar="URL", help="the service, e.g. http://127.0.0.1:8000")
    upload.add_argument("--key", required=True, metavar="KEY", help="API key (member of the project)")
    upload.add_argument("--project", required=True, type=int, metavar="P", help="project id")
    upload.add_argument("--capture", required=True, type=int, metavar="C", help="photo capture id")
    upload.add_argument("--part-size", type=int, default=8, metavar="MiB", help="part size in MiB (default 8)")
    upload.add_argument("--parallel", type=int, default=4, metavar="N", help="parts in flight at once (default 4)")
    upload.add_argument("--retries", type=int, default=5, metavar="N", help="tries per call beyond the first")
    upload.set_defaults(run=run_upload)


def run_upload(args: argparse.Namespace) -> int:
    import httpx

    headers = {"Authorization": f"Bearer {args.key}"}
    with httpx.Client(base_url=args.api.rstrip("/"), headers=headers, timeout=120) as http:
        files = photo_files(args.folder)
        stats = upload_photos(http, args.project, args.capture, args.folder, part_size=args.part_size << 20,
                              parallel=args.parallel, retries=args.retries,
                              progress=Progress(sum(f.size for f in files)))
    added = len(stats.result.get("result", {}).get("added", []))
    print(f"upload {stats.upload_id}: {added} photos in capture {args.capture} "
          f"({stats.parts_sent} parts sent, {stats.parts_already_there} already there, {stats.retries} retries)")
    return 0
