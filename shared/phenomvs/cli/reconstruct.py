"""``phenomvs reconstruct PHOTO_DIR --out DIR`` and ``phenomvs process PHOTO_DIR --out DIR``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phenomvs.cli.args import non_negative_int, positive_int
from phenomvs.reconstruct.options import ReconstructOptions  # light: pycolmap comes with the run


def register(commands) -> None:
    rec = commands.add_parser("reconstruct", help="photos of a plant to a metric dense cloud",
                              description="Reconstruct a plant from photos (in PHOTO_DIR or one level of subfolders, "
                                          "one per camera ring) with pycolmap: sparse model, cameras, dense cloud "
                                          "(metres, z up, ground at z = 0 when markers are seen) and a report.")
    _add_reconstruct_arguments(rec)
    rec.add_argument("--rig", type=Path, metavar="RIG",
                     help="calibrated cameras (a rig file, a HALCON folder or a COLMAP text model): no pose "
                          "estimation; silhouettes and voxel carving, as 'phenomvs rig reconstruct' (see docs/rig.md)")
    rec.set_defaults(run=run_reconstruct)
    proc = commands.add_parser("process", help="photos to traits: reconstruct, then measure the cloud",
                               description="Reconstruct PHOTO_DIR into OUT/reconstruction, then measure the dense "
                                           "cloud and write what 'phenomvs traits --out' writes into OUT.")
    _add_reconstruct_arguments(proc)
    proc.set_defaults(run=run_process)


def _add_reconstruct_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("photos", type=Path, metavar="PHOTO_DIR", help="folder of photos (JPEG/PNG/TIFF)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    defaults = ReconstructOptions()
    parser.add_argument("--working-size", type=int, default=defaults.working_size, metavar="PX",
                        help=f"longer side photos are reduced to (0 keeps them; default {defaults.working_size})")
    parser.add_argument("--dense-size", type=positive_int, default=defaults.dense_size, metavar="PX",
                        help=f"longer side of the depth maps (default {defaults.dense_size})")
    parser.add_argument("--max-features", type=non_negative_int, default=defaults.max_features, metavar="N",
                        help="SIFT features an image (default 0: 2048 from 80 photos, where neighbours are close, "
                             "else 4096)")
    parser.add_argument("--matcher", choices=("auto", "exhaustive", "ring", "sequential"), default="auto",
                        help="pairs to match: auto (exhaustive up to 25 photos, else ring), exhaustive, ring "
                             "(neighbours in each subfolder's ring, closed, and across rings), sequential")
    parser.add_argument("--mapper", choices=("incremental", "global"), default="incremental")
    parser.add_argument("--dense", choices=("auto", "sgbm", "patch_match", "none"), default="auto",
                        help="dense method: auto (PatchMatch with CUDA, else SGBM), or none (sparse points only)")
    parser.add_argument("--marker-size-mm", type=float, default=40.0, metavar="MM",
                        help="side of the printed ArUco markers (default 40, as 'phenomvs markers' prints)")
    parser.add_argument("--marker-height-mm", type=float, default=0.0, metavar="MM",
                        help="height of the markers above the ground (on a pot or board; default 0)")
    parser.add_argument("--marker-dictionary", default="DICT_4X4_50", metavar="NAME", help="OpenCV ArUco dictionary")
    parser.add_argument("--marker-distance", metavar="A,B,MM",
                        help="fallback scale: distance in mm between the centres of markers A and B")
    parser.add_argument("--scale-factor", type=float, metavar="S", help="fallback scale: metres per model unit")
    parser.add_argument("--from", dest="start_stage", metavar="STAGE",
                        help="resume in --out from this stage (intake, features, matching, mapping, scale, "
                             "undistort, dense, fusion)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def options_from_args(args: argparse.Namespace):
    from phenomvs.errors import PhenoMVSError

    distance = None
    if args.marker_distance:
        try:
            a, b, mm = args.marker_distance.split(",")
            distance = (int(a), int(b), float(mm) / 1000.0)
        except ValueError:
            raise PhenoMVSError(f"--marker-distance must be A,B,MM (two marker ids and millimetres), "
                                f"got {args.marker_distance!r}") from None
    return ReconstructOptions(
        working_size=args.working_size, dense_size=args.dense_size, max_features=args.max_features,
        matcher=args.matcher, mapper=args.mapper, dense=args.dense,
        marker_side=args.marker_size_mm / 1000.0 if args.marker_size_mm else None,
        marker_height=args.marker_height_mm / 1000.0, marker_dictionary=args.marker_dictionary,
        marker_distance=distance, scale_factor=args.scale_factor, start_stage=args.start_stage)


def _reconstruct(args: argparse.Namespace, out_dir: Path):
    from phenomvs.reconstruct import reconstruct
    from phenomvs.reconstruct.progress import terminal_bar

    progress = None if args.quiet or not sys.stderr.isatty() else terminal_bar()
    return reconstruct(args.photos, out_dir, options_from_args(args), progress=progress)


def summary_lines(report: dict) -> list[str]:
    s = report["summary"]
    scale = (f"metric ({s['scale_source']}, residual {s['scale_residual'] * 100:.2f}%)"
             if s["metric"] and s.get("scale_residual") is not None
             else f"metric ({s['scale_source']})" if s["metric"] else "NOT metric (no markers or scale)")
    lines = [f"photos: {s['photos_used']} used of {s['photos_found']}, {s['registered']} registered",
             f"sparse: {s['sparse_points']} points, reprojection error {s['mean_reprojection_error_px']:.2f} px, "
             f"track length {s['mean_track_length']:.1f}",
             f"scale: {scale}; gravity: {s['gravity']}; markers: {s['markers_found']}",
             f"dense: {s['dense_points']} points; {s['total_seconds']:.0f} s, peak {s['peak_rss_mb']:.0f} MB"]
    lines += [f"rejected {r['photo']}: {r['reason']}" for r in s["rejected"]]
    lines += [f"note: {n}" for n in s["notes"]]
    return lines


def run_reconstruct(args: argparse.Namespace) -> int:
    from phenomvs.report import dumps

    if args.rig is not None:
        from phenomvs.cli.rig import summary_text
        from phenomvs.rig import RigOptions, reconstruct_rig

        rig_result = reconstruct_rig(args.photos, args.rig, args.out, RigOptions())
        print(dumps(rig_result.report) if args.json else summary_text(rig_result))
        return 0
    result = _reconstruct(args, args.out)
    if args.json:
        print(dumps(result.report))
    else:
        print("\n".join(summary_lines(result.report)))
        print(f"cloud: {result.cloud_path}\nreport: {result.report_path}")
    return 0


def run_process(args: argparse.Namespace) -> int:
    from phenomvs.pipeline import measure_plant
    from phenomvs.pipeline.outputs import write_plant_outputs
    from phenomvs.reconstruct.pipeline import traits_input
    from phenomvs.report import dumps, trait_table

    result = _reconstruct(args, args.out / "reconstruction")
    cloud, options = traits_input(result.out_dir)
    measurement = measure_plant(cloud, options)
    write_plant_outputs(args.out, measurement)
    if args.json:
        print(dumps({"reconstruction": result.report["summary"], "traits": measurement.result}))
    else:
        print("\n".join(summary_lines(result.report)))
        print(trait_table(measurement.result))
    return 0
