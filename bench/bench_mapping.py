"""Mapping alone: COLMAP's incremental mapper with its own settings beside PhenoMVS's, on the same matches.

    .venv/bin/python bench/bench_mapping.py RUN_DIR [--repeat N]

``RUN_DIR`` is a kept PhenoMVS reconstruction (``bench/bench_reconstruct.py --keep DIR`` writes one under
``DIR/<name>``): its ``matching/database.db`` and ``intake/images`` are mapped once per setting and repeat,
alternating, in this process. For each run: wall and CPU seconds, photos registered, points, mean
reprojection error, and the largest camera-centre difference from the first COLMAP-settings model after a
similarity alignment, over the ring radius. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def centre_difference(reference: dict[str, np.ndarray], centres: dict[str, np.ndarray]) -> float:
    """Largest distance between the camera centres (name -> (3,)) of two models after the similarity that
    maps ``centres`` onto ``reference`` best (Umeyama), over the mean horizontal radius of ``reference``."""
    names = sorted(set(reference) & set(centres))
    a = np.array([reference[n] for n in names])
    b = np.array([centres[n] for n in names])
    a0, b0 = a - a.mean(0), b - b.mean(0)
    u, s, vt = np.linalg.svd(b0.T @ a0)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = (u @ d @ vt).T
    scale = (s * np.diag(d)).sum() / (b0**2).sum()
    error = np.linalg.norm(scale * b0 @ rotation.T - a0, axis=1)
    return float(error.max() / np.linalg.norm(a0[:, :2], axis=1).mean())


def map_once(database: Path, images: Path, options) -> dict:
    import pycolmap

    out = Path(tempfile.mkdtemp(prefix="bench_mapping_"))
    try:
        pycolmap.set_random_seed(0)
        wall, cpu = time.perf_counter(), _cpu_seconds()
        models = pycolmap.incremental_mapping(database, images, out, options)
        wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if not models:
        raise SystemExit("no model: is RUN_DIR a kept reconstruction with matching/database.db?")
    model = max(models.values(), key=lambda r: r.num_reg_images())
    return {"wall_s": wall, "cpu_s": cpu, "registered": model.num_reg_images(), "points": model.num_points3D(),
            "reprojection_px": model.compute_mean_reprojection_error(),
            "centres": {image.name: image.projection_center() for image in model.images.values()}}


def main() -> None:
    import pycolmap

    from phenomvs.reconstruct.mapping import incremental_options

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    database = args.run_dir / "matching" / "database.db"
    images = args.run_dir / "intake" / "images"
    if not database.is_file() or not images.is_dir():
        sys.exit(f"{args.run_dir} holds no matching/database.db and intake/images")
    work = Path(tempfile.mkdtemp(prefix="bench_mapping_db_"))
    copy = work / "database.db"
    shutil.copyfile(database, copy)  # the mapper only reads it; a copy keeps the kept run untouched anyway

    def colmap_settings():
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads, options.random_seed, options.min_model_size = -1, 0, 3
        return options

    settings = {"COLMAP's": colmap_settings, "PhenoMVS's": incremental_options}
    rows, reference = [], None
    for repeat in range(args.repeat):
        for name, make in settings.items():
            run = map_once(copy, images, make())
            reference = reference or run["centres"]
            run["difference"] = centre_difference(reference, run["centres"])
            rows.append((name, repeat + 1, run))
            print(f"{name} #{repeat + 1}: {run['wall_s']:.1f} s", file=sys.stderr, flush=True)
    shutil.rmtree(work, ignore_errors=True)
    print("| settings | run | wall (CPU) s | registered | points | reprojection | camera centres vs the first |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, repeat, run in rows:
        print(f"| {name} | {repeat} | {run['wall_s']:.1f} ({run['cpu_s']:.1f}) | {run['registered']} | "
              f"{run['points']} | {run['reprojection_px']:.3f} px | {100 * run['difference']:.3f} % |")


if __name__ == "__main__":
    main()
