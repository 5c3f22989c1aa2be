"""Benchmark of the calibrated-rig path (phenomvs.rig): the real TomatoWUR cabinet views and the rig twin.

    .venv/bin/python bench/bench_rig.py            # both (about 5 minutes on 2 cores)
    .venv/bin/python bench/bench_rig.py --quick    # coarser voxels, no leave-one-out
    .venv/bin/python bench/bench_rig.py --quick --no-real   # the twin only

Real set (``../shared/data/tomatowur_marvin_views``, 11 photos, HALCON calibration): time per stage,
per-view IoU of the pole-free cloud's projection with the annotated plant pixels and the share of
annotated stem pixels covered; the same for leave-one-view-out carving (the held-out view's photo is
not used, so its score is a true test of the geometry); the pole filter against the pole pixels;
plant height / width / depth. Rig twin (stage-4 twin, 15 cameras in 3 rings, division-model lenses,
white background): Chamfer distance and F-score of the carved cloud to the true plant mesh, and traits
beside the truth. Both sets also with the dense stage (``RigOptions(dense=True)``: SGBM + fusion
inside the hull, :mod:`phenomvs.rig.dense`): the cloud the pipeline kept, and the dense cloud itself
(``dense.ply``) scored the same way, used or not. Writes bench/results/rig.json and prints Markdown for
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
REAL = "tomatowur_marvin_views"
TRAITS = ("plant_height", "plant_width", "plant_depth", "stem_length", "leaf_number", "node_number")


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_real(voxel: float, leave_one_out: bool) -> dict | None:
    from PIL import Image

    from phenomvs.rig.carve import CarveView, carve
    from phenomvs.rig.evaluate import view_scores
    from phenomvs.rig.io import read_halcon_dir
    from phenomvs.rig.pipeline import RigOptions, reconstruct_rig
    from phenomvs.rig.silhouette import iou, plant_silhouette
    from phenomvs.rig.validate import assign_photos
    from phenomvs.settings import data_dir

    root = data_dir() / REAL
    if not root.exists():
        print(f"skipping the real set: {root} is absent", file=sys.stderr)
        return None
    photos = root / "example_data" / "images" / "Harvest_02_PotNr_27"
    labels = root / "example_data" / "annotations" / "Harvest_02_PotNr_27"
    rig = read_halcon_dir(root / "camera_params_marvin")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        result = reconstruct_rig(photos, rig, tmp, RigOptions(photos="*cam_??.png", voxel=voxel, labels_dir=str(labels),
                                                              triangulate=True))
        total = time.perf_counter() - start
    rep = result.report
    out = {"voxel_m": voxel, "seconds": rep["seconds"], "seconds_total": round(total, 2),
           "peak_rss_mb": round(peak_rss_mb(), 1), "points": rep["carve"]["surface_points"],
           "evaluate": rep["evaluate"], "pole": rep["pole"], "triangulate": rep.get("triangulate"),
           "traits": {k: rep["traits"].get(k) for k in TRAITS} if "plant_height" in rep.get("traits", {}) else
           rep.get("traits"), "extent_m": rep["frame"]["extent_m"]}
    pairs = assign_photos(rig, photos, "*cam_??.png")
    images = [np.asarray(Image.open(p).convert("RGB")) for _, p in pairs]
    sils = [plant_silhouette(im) for im in images]
    labs = [np.asarray(Image.open(labels / p.name)) for _, p in pairs]
    out["silhouette_iou"] = {c.name: round(iou(s, np.isin(lab, (1, 2, 3, 4)), lab != 255), 4)
                             for (c, _), s, lab in zip(pairs, sils, labs)}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        dense = reconstruct_rig(photos, rig, tmp, RigOptions(photos="*cam_??.png", voxel=voxel, labels_dir=str(labels),
                                                             traits=False, dense=True))
        dense_total = time.perf_counter() - start
        out["dense"] = dense_variant(dense.report, dense_total, Path(tmp) / "dense.ply", dense.rig_path, labs, voxel)
    if leave_one_out:
        bounds = np.asarray(rep["carve"]["bounds_m"])
        loo = {}
        start = time.perf_counter()
        for k, (cam, _) in enumerate(pairs):
            views = [CarveView(c, s) for i, ((c, _), s) in enumerate(zip(pairs, sils)) if i != k]
            hull = carve(views, bounds, voxel=voxel, min_views=4, final_reach=0.5)
            loo[cam.name] = view_scores(hull.centres[hull.surface], cam, labs[k], hull.voxel, plant_classes=(1, 2, 3, 4))
        out["leave_one_out"] = {"views": loo, "seconds": round(time.perf_counter() - start, 1),
                                "mean_iou": float(np.mean([v["iou"] for v in loo.values()])),
                                "mean_stem_coverage": float(np.nanmean([v["stem_coverage"] for v in loo.values()]))}
    return out


def dense_variant(rep: dict, total: float, dense_path: Path, rig_path: Path, labels: list, voxel: float,
                  truth: np.ndarray | None = None) -> dict:
    """The dense run's numbers: its report's dense stage, time, and the dense cloud (``dense.ply``) itself
    projected against the labels (and, with ``truth`` (N, 3), its distances to the true surface)."""
    from phenomvs.cloud.io import read_cloud
    from phenomvs.evaluate import cloud_distances
    from phenomvs.rig.evaluate import score_views
    from phenomvs.rig.io import read_rig

    out = {"seconds": rep["seconds"], "seconds_total": round(total, 2), "stage": rep.get("dense"),
           "kept_projection": rep.get("evaluate", {}).get("cloud_with_pole", {}).get("mean")}
    if dense_path.exists():
        points = read_cloud(dense_path).points  # the gravity frame of the run, as its rig.yaml
        cams = list(read_rig(rig_path))
        out["dense_cloud_projection"] = score_views(points, cams, labels, voxel, plant_classes=(1, 2, 3, 4))["mean"]
        if truth is not None:
            above = points[points[:, 2] > voxel]
            out["dense_cloud_distances"] = {f"{int(t * 1000)}mm": cloud_distances(above, truth, threshold=t).as_dict()
                                            for t in (0.005, 0.01)} if len(above) else None
    return out


def bench_twin(voxel: float, width: int, height: int) -> dict:
    from phenomvs.cloud.io import read_cloud
    from phenomvs.evaluate import cloud_distances
    from phenomvs.rig.io import read_rig
    from phenomvs.rig.pipeline import RigOptions, reconstruct_rig
    from phenomvs.synth import make_twin
    from phenomvs.synth.rig_capture import cabinet_rig, plant_surface_points, render_rig_capture

    twin = make_twin(4, seed=3, n_points=20_000)
    rig = cabinet_rig(float(twin.mesh.vertices[:, 2].max()), width=width, height=height, kappa=-0.02,
                      fov_vertical_deg=56.0)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        cap = render_rig_capture(twin, Path(tmp) / "capture", rig)
        render_s = time.perf_counter() - start
        start = time.perf_counter()
        result = reconstruct_rig(cap.image_dir, cap.rig_path, Path(tmp) / "out",
                                 RigOptions(voxel=voxel, labels_dir=str(cap.label_dir)))
        total = time.perf_counter() - start
        cloud = read_cloud(result.plant_path)
        truth = plant_surface_points(twin.mesh, 200_000)
        from PIL import Image

        labels = [np.asarray(Image.open(cap.label_dir / f"{c.name}.png")) for c in read_rig(result.rig_path)]
        start = time.perf_counter()
        dense = reconstruct_rig(cap.image_dir, cap.rig_path, Path(tmp) / "dense",
                                RigOptions(voxel=voxel, labels_dir=str(cap.label_dir), traits=False, dense=True))
        dense_total = time.perf_counter() - start
        dense_out = dense_variant(dense.report, dense_total, Path(tmp) / "dense" / "dense.ply", dense.rig_path, labels,
                                  voxel, truth)
        kept = read_cloud(dense.plant_path).points
        kept = kept[kept[:, 2] > voxel]
        dense_out["kept_cloud_distances"] = {f"{int(t * 1000)}mm": cloud_distances(kept, truth, threshold=t).as_dict()
                                             for t in (0.005, 0.01)}
    above = cloud.points[cloud.points[:, 2] > voxel]  # the soil (z = 0) and pot are not plant
    dist = {f"{int(t * 1000)}mm": cloud_distances(above, truth, threshold=t).as_dict() for t in (0.005, 0.01)}
    rep = result.report
    traits = rep.get("traits", {})
    return {"voxel_m": voxel, "image_size": [width, height], "cameras": len(rig), "render_seconds": round(render_s, 2),
            "seconds": rep["seconds"], "seconds_total": round(total, 2), "distances": dist,
            "projection": rep["evaluate"]["plant_without_pole"]["mean"], "pole_found": rep["pole"]["found"],
            "traits": {k: [traits.get(k), twin.truth.get(k)] for k in TRAITS}, "dense": dense_out}


def markdown(real: dict | None, twin: dict) -> str:
    lines = []
    if real is not None:
        ev = real["evaluate"]["plant_without_pole"]
        lines += ["### Calibrated rig: real TomatoWUR cabinet views (11 photos, 1080x1920, HALCON calibration)", "",
                  f"Voxel {real['voxel_m'] * 1000:g} mm, {real['points']} surface points, "
                  f"{real['seconds_total']} s in all ({', '.join(f'{k} {v:g} s' for k, v in real['seconds'].items())}), "
                  f"peak RSS {real['peak_rss_mb']} MB.", "",
                  "| view | silhouette IoU | cloud IoU (pole removed) | stem covered | leave-one-out IoU | "
                  "leave-one-out stem covered |", "|---|---|---|---|---|---|"]
        loo = real.get("leave_one_out", {}).get("views", {})
        for name, v in ev["views"].items():
            lo = loo.get(name)
            lines.append(f"| {name} | {real['silhouette_iou'][name]:.3f} | {v['iou']:.3f} | {v['stem_coverage']:.3f} | "
                         + (f"{lo['iou']:.3f} | {lo['stem_coverage']:.3f} |" if lo else "- | - |"))
        lines.append(f"| mean | {np.mean(list(real['silhouette_iou'].values())):.3f} | {ev['mean']['iou']:.3f} | "
                     f"{ev['mean']['stem_coverage']:.3f} | "
                     + (f"{real['leave_one_out']['mean_iou']:.3f} | {real['leave_one_out']['mean_stem_coverage']:.3f} |"
                        if loo else "- | - |"))
        t = real["traits"] or {}
        pole = real["evaluate"].get("pole", {})
        lines += ["", "Traits (pole removed): " + ", ".join(f"{k} {t.get(k):.3f}" if isinstance(t.get(k), float)
                                                              else f"{k} {t.get(k)}" for k in TRAITS),
                  f"Cloud extent (with pot and pole) {real['extent_m']} m.",
                  f"Pole: {real['pole'].get('removed_points')} points removed; annotated pole pixels within its "
                  f"projected radius + 3 px: {pole.get('axis_vs_pole_pixels', {}).get('mean_within_radius')}; "
                  f"removed points cover {pole.get('removed_points_vs_pole_pixels', {}).get('mean', {}).get('recall', 0):.3f}"
                  " of the pole pixels.",
                  f"Triangulation with the given poses: {real['triangulate']}", ""]
    d5, d10 = twin["distances"]["5mm"], twin["distances"]["10mm"]
    lines += ["### Calibrated rig: digital twin (stage 4, 15 cameras in 3 rings, division-model lenses)", "",
              f"{twin['image_size'][0]}x{twin['image_size'][1]} px, voxel {twin['voxel_m'] * 1000:g} mm; render "
              f"{twin['render_seconds']} s, reconstruction {twin['seconds_total']} s.", "",
              "| Chamfer | cloud->mesh precision @5 mm | mesh->cloud recall @5 mm | F @5 mm | F @10 mm | "
              "projection IoU |", "|---|---|---|---|---|---|",
              f"| {d5['chamfer'] * 1000:.1f} mm | {d5['precision']:.3f} | {d5['recall']:.3f} | {d5['f_score']:.3f} | "
              f"{d10['f_score']:.3f} | {twin['projection']['iou']:.3f} |", "",
              "| trait | rig path | truth |", "|---|---|---|"]
    for k, (got, want) in twin["traits"].items():
        fmt = (lambda v: f"{v:.3f}" if isinstance(v, float) else str(v))
        lines.append(f"| {k} | {fmt(got)} | {fmt(want)} |")
    lines += ["", *dense_markdown(real, twin)]
    return "\n".join(lines)


def dense_markdown(real: dict | None, twin: dict) -> list[str]:
    """Hull against dense, side by side (twin: distances to the true surface; both: projection IoU)."""
    dense = twin.get("dense") or {}
    stage = dense.get("stage") or {}
    lines = ["### Calibrated rig: visual hull against the dense stage (`RigOptions(dense=True)`)", "",
             f"Twin: the dense stage {stage.get('cloud', 'did not run')}; matching {stage.get('matching')}.", "",
             "| twin cloud | points | Chamfer | precision @5 mm | recall @5 mm | F @5 mm | precision @10 mm | "
             "F @10 mm | seconds |", "|---|---|---|---|---|---|---|---|---|"]

    def row(name, dist, points, seconds):
        if not dist:
            return f"| {name} | {points} | - | - | - | - | - | - | {seconds} |"
        d5, d10 = dist["5mm"], dist["10mm"]
        return (f"| {name} | {points} | {d5['chamfer'] * 1000:.1f} mm | {d5['precision']:.3f} | {d5['recall']:.3f} | "
                f"{d5['f_score']:.3f} | {d10['precision']:.3f} | {d10['f_score']:.3f} | {seconds} |")

    lines.append(row("visual hull", twin["distances"], "-", twin["seconds_total"]))
    lines.append(row("dense cloud (dense.ply)", dense.get("dense_cloud_distances"), stage.get("points", 0),
                     dense.get("seconds_total")))
    lines.append(row("kept by the dense run", dense.get("kept_cloud_distances"), "-", dense.get("seconds_total")))
    if real is not None and real.get("dense"):
        rd = real["dense"]
        st = rd.get("stage") or {}
        proj = rd.get("dense_cloud_projection") or {}
        hull = real["evaluate"]["cloud_with_pole"]["mean"]
        lines += ["", f"Real views: the dense stage {st.get('cloud')}; matching {st.get('matching')}; "
                      f"{rd['seconds_total']} s in all (dense stage {rd['seconds'].get('dense')} s).", "",
                  "| real cloud | projection IoU | precision | recall |", "|---|---|---|---|",
                  f"| visual hull (with pole) | {hull['iou']:.3f} | {hull['precision']:.3f} | {hull['recall']:.3f} |"]
        if proj:
            lines.append(f"| dense cloud (dense.ply, with pole) | {proj['iou']:.3f} | {proj['precision']:.3f} | "
                         f"{proj['recall']:.3f} |")
        kept = rd.get("kept_projection")
        if kept:
            lines.append(f"| kept by the dense run (with pole) | {kept['iou']:.3f} | {kept['precision']:.3f} | "
                         f"{kept['recall']:.3f} |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-real", action="store_true", help="skip the real TomatoWUR views")
    args = parser.parse_args(argv)
    voxel = 0.008 if args.quick else 0.004
    real = None if args.no_real else bench_real(voxel, leave_one_out=not args.quick)
    twin = bench_twin(0.006 if args.quick else 0.004, 270 if args.quick else 360, 360 if args.quick else 480)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "rig.json").write_text(json.dumps({"real": real, "twin": twin}, indent=1, default=float) + "\n")
    print(markdown(real, twin))
    return 0


if __name__ == "__main__":
    sys.exit(main())
