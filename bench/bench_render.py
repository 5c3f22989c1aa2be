"""Photo renderer benchmark: time to render twin captures, marker corner error, SIFT texture.

    .venv/bin/python bench/bench_render.py            # 100 photos at 1600 px (2 rings), 30 at 640 px (1 ring)
    .venv/bin/python bench/bench_render.py --quick    # 10 and 10, for a smoke run

The plant is the stage-7 benchmark twin (seed 7, a fruiting plant about 1.5 m
tall) that bench/run_bench.py measures. Each capture runs in its own process
so its peak RSS is its own. Per capture: seconds for the scene (meshes, ray
casting structure, marker visibility), rendering (rays and shading), encoding
(JPEG with EXIF, masks) and writing the rest; then, on the written JPEGs,
ArUco corners found by :func:`phenomvs.markers.detect_markers` against the
true corners projected with the true cameras (only markers the camera sees
whole, with sides of at least 12 px; 40 mm markers at 1600 px, 80 mm at
640 px, where they are as many pixels wide as 32 mm at 1600 px), with our edge-line corners and OpenCV's
sub-pixel ones, and SIFT keypoints and ratio-test
matches between ring neighbours on a few photos.

Writes bench/results/render.json and prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _capture_row(n_photos: int, width: int, rings: int, marker_mm: float) -> dict:
    """Run in a child process: make the twin, render, then score markers and texture on the written files."""
    import cv2

    from phenomvs.markers import detect_markers
    from phenomvs.synth import make_twin
    from phenomvs.synth.photos import CaptureSpec, read_markers, render_capture

    start = time.perf_counter()
    twin = make_twin(7, seed=7, n_points=1000)
    twin_seconds = time.perf_counter() - start
    spec = CaptureSpec(n_photos=n_photos, width=width, ring_count=rings, marker_size=marker_mm / 1000.0)
    with tempfile.TemporaryDirectory() as tmp:
        start, cpu = time.perf_counter(), time.process_time()
        capture = render_capture(twin, tmp, spec)
        total, cpu = time.perf_counter() - start, time.process_time() - cpu  # CPU: all threads
        side, corners = read_markers(capture.markers_path)
        scores = {}
        for refine in ("lines", "subpix"):  # ours, and OpenCV's own sub-pixel corners
            errors, radial, visible, detected, with_markers = [], [], 0, 0, 0
            for camera in capture.cameras:
                gray = cv2.imread(str(capture.image_path(camera)),
                                  cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
                found = detect_markers(gray, refine=refine)
                with_markers += bool(found)
                for marker_id in camera.markers_visible:
                    projected, _ = camera.project(corners[marker_id])
                    if np.linalg.norm(np.roll(projected, -1, axis=0) - projected, axis=1).min() < 12:
                        continue
                    visible += 1
                    if marker_id in found:
                        detected += 1
                        errors.append(np.linalg.norm(found[marker_id] - projected, axis=1))
                        centre = projected.mean(axis=0)
                        radial.append(np.linalg.norm(found[marker_id] - centre, axis=1)
                                      - np.linalg.norm(projected - centre, axis=1))
            errors = np.concatenate(errors) if errors else np.array([np.nan])
            radial = np.concatenate(radial) if radial else np.array([np.nan])
            scores[refine] = {"photos_with_markers": with_markers, "markers_whole": visible, "markers_found": detected,
                              "mean": float(np.mean(errors)), "median": float(np.median(errors)),
                              "p95": float(np.percentile(errors, 95)), "max": float(np.max(errors)),
                              "radial_bias": float(np.mean(radial))}
        sift = cv2.SIFT_create()
        matcher = cv2.BFMatcher()
        sample = [c for c in capture.cameras if c.group == capture.cameras[0].group][:4]
        features = [sift.detectAndCompute(cv2.imread(str(capture.image_path(c)), cv2.IMREAD_GRAYSCALE), None)
                    for c in sample]
        matches = []
        for (_, a), (_, b) in zip(features, features[1:]):
            pairs = matcher.knnMatch(a, b, k=2)
            matches.append(sum(m.distance < 0.8 * n.distance for m, n in pairs))
        plant_share = []
        for camera in capture.cameras[:: max(1, len(capture.cameras) // 8)]:
            mask = cv2.imread(str(capture.masks_dir / f"{camera.name}.png"), cv2.IMREAD_GRAYSCALE)
            plant_share.append(float((mask > 0).mean()))
    return {
        "photos": n_photos, "width": width, "height": spec.height, "rings": rings, "marker_mm": marker_mm,
        "twin_seconds": twin_seconds, "seconds": total, "cpu_seconds": cpu, "per_photo": total / n_photos,
        "stages": capture.timings,
        "rss_peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "corner_error_px": scores,
        "sift_keypoints": [len(k) for k, _ in features], "sift_neighbour_matches": matches,
        "plant_pixel_share": float(np.mean(plant_share)),
    }


def run_in_child(n_photos: int, width: int, rings: int, marker_mm: float) -> dict:
    code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_render; "
            f"print(json.dumps(bench_render._capture_row({n_photos}, {width}, {rings}, {marker_mm})))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> str:
    lines = ["| capture | scene | render | encode | write | total | CPU | per photo | RSS peak | SIFT keypoints a photo | "
             "neighbour matches | plant pixels |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        s = r["stages"]
        lines.append(
            f"| {r['photos']} x {r['width']} x {r['height']} px, {r['rings']} ring(s) "
            f"| {s['scene']:.1f} s | {s['render']:.1f} s | {s['encode']:.1f} s | {s['write']:.1f} s "
            f"| **{r['seconds']:.1f} s** | {r['cpu_seconds']:.1f} s | {r['per_photo']:.2f} s | {r['rss_peak_mib']:.0f} MiB "
            f"| {int(np.mean(r['sift_keypoints']))} | {int(np.mean(r['sift_neighbour_matches']))} "
            f"| {100 * r['plant_pixel_share']:.0f} % |")
    lines += ["", "| capture | markers | corners | photos with markers | whole markers found | "
              "corner error mean / median / p95 / max | radial bias |", "|---|---|---|---:|---:|---|---:|"]
    for r in rows:
        for refine, name in (("lines", "edge lines (ours)"), ("subpix", "OpenCV sub-pixel")):
            e = r["corner_error_px"][refine]
            lines.append(f"| {r['photos']} x {r['width']} px | {r['marker_mm']:g} mm | {name} "
                         f"| {e['photos_with_markers']}/{r['photos']} | {e['markers_found']}/{e['markers_whole']} "
                         f"| {e['mean']:.2f} / {e['median']:.2f} / {e['p95']:.2f} / {e['max']:.2f} px "
                         f"| {e['radial_bias']:+.2f} px |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="10 photos each, for a smoke run")
    args = parser.parse_args()
    plans = ([(10, 1600, 2, 40.0), (10, 640, 1, 80.0)] if args.quick
             else [(100, 1600, 2, 40.0), (30, 640, 1, 80.0)])
    rows = [run_in_child(*plan) for plan in plans]
    RESULTS.mkdir(exist_ok=True)
    result = {"machine": {"python": platform.python_version(), "cpu_count": __import__("os").cpu_count(),
                          "platform": platform.platform()},
              "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": rows}
    (RESULTS / ("render_quick.json" if args.quick else "render.json")).write_text(json.dumps(result, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
