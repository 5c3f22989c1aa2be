"""Reconstruction benchmark: a twin photo capture end to end, beside pycolmap with its defaults.

    .venv/bin/python bench/bench_reconstruct.py                      # 100 photos, 2 rings, 1600 px
    .venv/bin/python bench/bench_reconstruct.py --photos 30 --width 640 --marker-size 0.08   # quick
    # one stage changed, the earlier ones reused from a kept run (their costs are that run's):
    .venv/bin/python bench/bench_reconstruct.py --skip-defaults --keep /tmp/b --capture /tmp/b/capture \
        --resume /tmp/b/phenomvs --start-stage mapping --name global --option mapper=global --tag global

PhenoMVS (``phenomvs.reconstruct`` with its default options) and pycolmap with its defaults
(full resolution, 8192 SIFT features with 2x upsampling, exhaustive matching, incremental mapping;
no dense stage: COLMAP's PatchMatch needs CUDA) run on the same photos in the same process, one
after the other. For each: wall and CPU seconds and peak resident memory per stage; accuracy
against the twin's truth: camera centres after a similarity alignment (error over the ring
radius), scale (PhenoMVS is metric from the markers; the defaults' scale is arbitrary), and the
cloud against the visible true mesh (PhenoMVS: its dense cloud; defaults: their sparse points).
Writes bench/results/reconstruct.json and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def render(out: Path, photos: int, width: int, rings: int, stage: int, seed: int, marker_size: float) -> dict:
    from phenomvs.synth import make_twin
    from phenomvs.synth.photos import CaptureSpec, render_capture

    start = time.perf_counter()
    twin = make_twin(stage, seed, n_points=20_000)
    render_capture(twin, out, CaptureSpec(n_photos=photos, width=width, ring_count=rings, marker_size=marker_size))
    return {"seconds": time.perf_counter() - start}


def parse_overrides(pairs: list[str]) -> dict:
    """``KEY=VALUE`` strings to option overrides; VALUE is read as JSON where it parses (numbers, null),
    else kept as a string (``mapper=global``)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--option wants KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run_phenomvs(capture: Path, work: Path, marker_size: float, overrides: dict | None = None,
                 resume: Path | None = None, start_stage: str | None = None) -> dict:
    """PhenoMVS on ``capture`` into ``work``; ``overrides`` change the default options; ``resume``
    (an earlier run's folder) is copied into ``work`` and the run restarts at ``start_stage``, so a
    change to a late stage is timed without rerunning the early ones (their costs come from that run)."""
    from phenomvs.cloud.io import read_cloud
    from phenomvs.reconstruct import ReconstructOptions, reconstruct
    from phenomvs.reconstruct.twin_check import camera_accuracy, cloud_accuracy

    floor_z = json.loads((capture / "cameras.json").read_text())["floor_z"]
    values = {"marker_side": marker_size, "marker_height": floor_z} | dict(overrides or {})
    if resume is not None:
        if work.exists():
            shutil.rmtree(work)
        shutil.copytree(resume, work)
        values["start_stage"] = start_stage
    options = ReconstructOptions.from_dict(values)
    result = reconstruct(capture / "images", work, options)
    cameras = camera_accuracy(result.cameras_path, capture / "cameras.json")
    cloud = cloud_accuracy(read_cloud(result.cloud_path).points, cameras.pop("transform"), capture / "mesh.ply",
                           capture / "cameras.json")
    stages = {k: v["cost"] for k, v in result.report["stages"].items()}
    return {"summary": result.report["summary"], "stages": stages, "cameras": cameras, "cloud": cloud,
            "options": result.report["options"], "resumed_at": start_stage if resume is not None else None}


def run_defaults(capture: Path, work: Path) -> dict:
    """pycolmap with its defaults: extract_features, match_exhaustive, incremental_mapping."""
    import numpy as np
    import pycolmap

    from phenomvs.reconstruct.mapping import camera_table, model_stats
    from phenomvs.reconstruct.progress import StageMeter
    from phenomvs.reconstruct.twin_check import camera_accuracy, cloud_accuracy

    work.mkdir(parents=True, exist_ok=True)
    database = work / "database.db"
    stages = {}
    pycolmap.logging.minloglevel = 2
    with StageMeter() as meter:
        pycolmap.extract_features(database, capture / "images", camera_mode=pycolmap.CameraMode.SINGLE,
                                  device=pycolmap.Device.cpu)
    stages["features"] = meter.as_dict()
    with StageMeter() as meter:
        pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
    stages["matching"] = meter.as_dict()
    (work / "sparse").mkdir(exist_ok=True)
    with StageMeter() as meter:
        models = pycolmap.incremental_mapping(database, capture / "images", work / "sparse")
    stages["mapping"] = meter.as_dict()
    best = max(models.values(), key=lambda r: r.num_reg_images())
    n_photos = len(json.loads((capture / "cameras.json").read_text())["images"])
    cameras_path = work / "cameras.json"
    cameras_path.write_text(json.dumps({"images": camera_table(best)}))
    cameras = camera_accuracy(cameras_path, capture / "cameras.json")
    points = np.array([p.xyz for p in best.points3D.values()])
    cloud = cloud_accuracy(points, cameras.pop("transform"), capture / "mesh.ply", capture / "cameras.json")
    summary = model_stats(best, n_photos, len(models))
    summary["mean_reprojection_error_px"] = summary["mean_reprojection_error"]
    return {"summary": summary, "stages": stages, "cameras": cameras,
            "cloud": cloud}


def table(result: dict) -> str:
    ours, ref = result["phenomvs"], result.get("defaults")
    rows = ["| stage | PhenoMVS s (CPU s) | peak MB | pycolmap defaults s (CPU s) | peak MB |", "|---|---|---|---|---|"]
    names = list(ours["stages"])
    for name in names:
        o = ours["stages"][name]
        r = (ref or {}).get("stages", {}).get(name)
        rows.append(f"| {name} | {o['seconds']:.1f} ({o['cpu_seconds']:.1f}) | {o['peak_rss_mb']:.0f} | "
                    + (f"{r['seconds']:.1f} ({r['cpu_seconds']:.1f}) | {r['peak_rss_mb']:.0f} |" if r else "— | — |"))
    total_o = sum(s["seconds"] for s in ours["stages"].values())
    total_r = sum(s["seconds"] for s in ref["stages"].values()) if ref else None
    rows.append(f"| **total** | **{total_o:.1f}** | | " + (f"**{total_r:.1f}** (sparse only) | |" if ref else "— | |"))
    lines = ["\n".join(rows), ""]
    acc = ["| accuracy | PhenoMVS | pycolmap defaults |", "|---|---|---|"]

    def both(key_path, fmt):
        def get(d):
            for k in key_path:
                d = d.get(k) if isinstance(d, dict) else None
            return d
        a, b = get(ours), get(ref) if ref else None
        return (fmt.format(a) if a is not None else "—"), (fmt.format(b) if b is not None else "—")

    for label, path, fmt in [
            ("registered", ("summary", "registered"), "{}"),
            ("mean reprojection error (px)", ("summary", "mean_reprojection_error_px"), "{:.3f}"),
            ("camera centre max error / ring radius", ("cameras", "max_error_over_radius"), "{:.3%}"),
            ("scale (truth per unit; PhenoMVS metric)", ("cameras", "scale"), "{:.4f}"),
            ("cloud points compared", ("cloud", "points_compared"), "{}"),
            ("cloud median error (m)", ("cloud", "median_error"), "{:.4f}"),
            ("Chamfer (m)", ("cloud", "chamfer"), "{:.4f}"),
            ("F-score at 5 mm", ("cloud", "f_score_5mm"), "{:.3f}")]:
        a, b = both(path, fmt)
        acc.append(f"| {label} | {a} | {b} |")
    if ref:
        sparse = ("features", "matching", "mapping")
        wall_o = sum(ours["stages"][k]["seconds"] for k in sparse)
        cpu_o = sum(ours["stages"][k]["cpu_seconds"] for k in sparse)
        wall_r = sum(ref["stages"][k]["seconds"] for k in sparse)
        cpu_r = sum(ref["stages"][k]["cpu_seconds"] for k in sparse)
        acc.append(f"| sparse stages (features, matching, mapping): wall s / CPU s | {wall_o:.1f} / {cpu_o:.1f} | "
                   f"{wall_r:.1f} / {cpu_r:.1f} |")
        acc.append(f"| sparse speed-up, wall / CPU | {wall_r / wall_o:.2f}x / {cpu_r / cpu_o:.2f}x | 1x |")
    lines.append("\n".join(acc))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", type=int, default=100)
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--rings", type=int, default=2)
    parser.add_argument("--stage", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--marker-size", type=float, default=0.04, help="marker side, m")
    parser.add_argument("--skip-defaults", action="store_true", help="leave out the pycolmap-defaults run")
    parser.add_argument("--keep", type=Path, help="keep the capture and outputs in this folder")
    parser.add_argument("--capture", type=Path, help="use this rendered capture (render_capture's folder) instead")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a PhenoMVS option other than its default (repeatable), e.g. mapper=global")
    parser.add_argument("--name", default="phenomvs", help="output subfolder of the PhenoMVS run (with --keep)")
    parser.add_argument("--resume", type=Path, help="an earlier PhenoMVS output folder to restart from")
    parser.add_argument("--start-stage", help="with --resume: the first stage to rerun (e.g. dense)")
    parser.add_argument("--tag", help="suffix of the results file name (bench/results/reconstruct[_tag].json)")
    args = parser.parse_args(argv)
    if args.resume is not None and args.start_stage is None:
        parser.error("--resume needs --start-stage")
    root = args.keep or Path(tempfile.mkdtemp(prefix="phenomvs-bench-rec-"))
    try:
        capture = args.capture or root / "capture"
        rendering = {"seconds": None} if args.capture else render(capture, args.photos, args.width, args.rings,
                                                                   args.stage, args.seed, args.marker_size)
        result = {"capture": {"photos": args.photos, "width": args.width, "rings": args.rings, "stage": args.stage,
                              "seed": args.seed, "marker_size": args.marker_size,
                              "render_seconds": rendering["seconds"]},
                  "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                              "load_average_1min": os.getloadavg()[0]},
                  "phenomvs": run_phenomvs(capture, root / args.name, args.marker_size,
                                           parse_overrides(args.option), args.resume, args.start_stage)}
        if not args.skip_defaults:
            result["defaults"] = run_defaults(capture, root / "defaults")
        RESULTS.mkdir(exist_ok=True)
        name = "reconstruct" if (args.photos, args.width) == (100, 1600) else f"reconstruct_{args.photos}x{args.width}"
        name += f"_{args.tag}.json" if args.tag else ".json"
        (RESULTS / name).write_text(json.dumps(result, indent=1, default=float))
        print(f"## Reconstruction: {args.photos} photos, {args.rings} ring(s), {args.width} px "
              f"(load average {result['machine']['load_average_1min']:.1f} on {os.cpu_count()} CPUs)\n")
        print(table(result))
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
