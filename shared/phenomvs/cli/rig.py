"""``phenomvs rig check|convert|reconstruct``: calibrated camera rigs (fixed cabinets, turntables)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(commands) -> None:
    rig = commands.add_parser("rig", help="calibrated camera rigs: check, convert, reconstruct",
                              description="Fixed calibrated cameras (a phenotyping cabinet) or a turntable.")
    sub = rig.add_subparsers(dest="rig_command", metavar="COMMAND")
    sub.required = True

    check = sub.add_parser("check", help="validate a rig and summarise it",
                           description="Read RIG (PhenoMVS .yaml/.json, a HALCON folder or a COLMAP text model), "
                                       "validate every camera and print a summary.")
    check.add_argument("rig", type=Path, metavar="RIG")
    check.add_argument("--photo-dir", type=Path, metavar="DIR", help="also pair the photos of DIR with the cameras")
    check.add_argument("--photos", dest="select", metavar="GLOB", help="only the photos of DIR matching GLOB")
    check.add_argument("--json", action="store_true", help="print the summary as JSON")
    check.set_defaults(run=run_check)

    convert = sub.add_parser("convert", help="HALCON or COLMAP calibration to a PhenoMVS rig file",
                             description="Convert a folder of HALCON *_param.dat/*_pose.dat (or a COLMAP text "
                                         "model) into a PhenoMVS rig file (.yaml or .json).")
    convert.add_argument("source", type=Path, metavar="HALCON_DIR")
    convert.add_argument("--out", type=Path, required=True, metavar="RIG.yaml")
    convert.add_argument("--pose-maps", choices=("camera_to_world", "world_to_camera"), default="camera_to_world",
                         help="what the HALCON poses transform (MaxiMarvin: camera_to_world, the default)")
    convert.add_argument("--photo-pattern", metavar="PATTERN",
                         help="each camera's photo glob from its number n, e.g. '*cam_{n:02d}.png'")
    convert.set_defaults(run=run_convert)

    rec = sub.add_parser("reconstruct", help="photos from calibrated cameras to a metric cloud and traits",
                         description="Silhouettes, voxel carving with the given cameras, gravity frame, support "
                                     "pole removal and traits; writes cloud.ply, plant.ply, rig.yaml, report.json.")
    add_reconstruct_arguments(rec)
    rec.set_defaults(run=run_reconstruct)


def add_reconstruct_arguments(parser: argparse.ArgumentParser, photos_positional: bool = True) -> None:
    if photos_positional:
        parser.add_argument("photo_dir", type=Path, metavar="PHOTO_DIR", help="folder of the rig's photos")
        parser.add_argument("--rig", type=Path, required=True, metavar="RIG",
                            help="rig file (.yaml/.json), HALCON folder or COLMAP text model")
        parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--photos", dest="select", metavar="GLOB", help="only the photos matching GLOB")
    parser.add_argument("--voxel-mm", type=float, default=4.0, metavar="MM", help="finest voxel edge (default 4)")
    parser.add_argument("--min-views", type=int, default=4, metavar="N",
                        help="views that must see a voxel (default 4)")
    parser.add_argument("--threshold", type=float, default=0.75, metavar="R",
                        help="silhouette: brightness ratio to the background below which a pixel is plant")
    parser.add_argument("--masks", type=Path, metavar="DIR", help="use these masks (same names) as silhouettes")
    parser.add_argument("--labels", type=Path, metavar="DIR",
                        help="2D annotations (TomatoWUR classes) to score the cloud against, per view")
    parser.add_argument("--keep-pole", action="store_true", help="do not remove the support pole")
    parser.add_argument("--no-traits", action="store_true", help="stop after the cloud")
    parser.add_argument("--triangulate", action="store_true", help="also triangulate SIFT matches (sparse.ply)")
    parser.add_argument("--dense", action="store_true",
                        help="dense matching (SGBM) on the undistorted photos inside the visual hull: the hull "
                             "less what the depth maps see through replaces it when it still covers the "
                             "silhouettes; the fused dense points go to dense.ply")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def options_from_args(args: argparse.Namespace):
    from phenomvs.errors import PhenoMVSError
    from phenomvs.rig.pipeline import RigOptions

    if not args.voxel_mm > 0:
        raise PhenoMVSError(f"--voxel-mm must be positive, got {args.voxel_mm}")
    if args.min_views < 1:
        raise PhenoMVSError(f"--min-views must be at least 1, got {args.min_views}")
    return RigOptions(photos=args.select, voxel=args.voxel_mm / 1000.0, min_views=args.min_views,
                      silhouette_threshold=args.threshold, mask_dir=str(args.masks) if args.masks else None,
                      labels_dir=str(args.labels) if args.labels else None, remove_pole=not args.keep_pole,
                      traits=not args.no_traits, triangulate=args.triangulate,
                      dense=bool(getattr(args, "dense", False)))


def run_check(args: argparse.Namespace) -> int:
    from phenomvs.rig.io import read_rig
    from phenomvs.rig.validate import assign_photos, check_rig

    rig = read_rig(args.rig)
    summary = check_rig(rig)
    if args.photo_dir is not None:
        pairs = assign_photos(rig, args.photo_dir, args.select)
        summary["photos"] = {cam.name: path.name for cam, path in pairs}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{args.rig}: {summary['cameras']} cameras, models {', '.join(summary['models'])}, "
              f"images {', '.join(summary['image_sizes'])}")
        print(f"  cameras look at {summary['centre_of_views_m']} m, from {summary['distance_to_centre_m'][0]} to "
              f"{summary['distance_to_centre_m'][1]} m away; up {summary['up'] or summary['up_from_cameras']}"
              f"{'' if summary['up'] else ' (from the cameras)'}")
        if "photos" in summary:
            print(f"  {len(summary['photos'])} photos paired: " +
                  ", ".join(f"{k}={v}" for k, v in summary["photos"].items()))
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from phenomvs.rig.io import read_colmap_text, read_halcon_dir, write_rig
    from phenomvs.rig.validate import check_rig

    if (args.source / "cameras.txt").exists():
        rig = read_colmap_text(args.source)
    else:
        rig = read_halcon_dir(args.source, pose_maps=args.pose_maps, photo_pattern=args.photo_pattern)
    check_rig(rig)
    write_rig(args.out, rig)
    print(f"{args.out}: {len(rig)} cameras")
    return 0


def run_reconstruct(args: argparse.Namespace) -> int:
    from phenomvs.reconstruct.progress import terminal_bar
    from phenomvs.rig.pipeline import reconstruct_rig

    progress = None if args.quiet or not sys.stderr.isatty() else terminal_bar()
    result = reconstruct_rig(args.photo_dir, args.rig, args.out, options_from_args(args), progress=progress)
    if args.json:
        print(json.dumps(result.report, indent=1, default=str))
    else:
        print(summary_text(result))
    return 0


def summary_text(result) -> str:
    rep = result.report
    dense = rep.get("dense") or {}
    points = dense["cloud_points"] if dense.get("used") else rep["carve"]["surface_points"]
    lines = [f"{result.cloud_path}: {points} points, voxel {rep['carve']['voxel_m'] * 1000:g} mm, "
             f"{len(rep['photos']['used'])} photos, {rep['seconds_total']:.1f} s",
             f"  up from {rep['frame']['up_source']}; {rep['frame']['ground']}",
             f"  pole: {'found, ' + str(rep['pole']['removed_points']) + ' points removed' if rep['pole']['found'] else 'none'}"
             f" -> {result.plant_path}"]
    if dense:
        lines.insert(1, f"  cloud: {dense['cloud']}")
    ev = rep.get("evaluate")
    if ev:
        m = ev["plant_without_pole"]["mean"]
        lines.append(f"  vs labels: IoU {m['iou']:.3f}, stem covered {m['stem_coverage']:.3f} (mean over views)")
    traits = rep.get("traits") or {}
    if "plant_height" in traits:
        lines.append(f"  plant height {traits['plant_height']:.3f} m, width {traits['plant_width']:.3f} m, "
                     f"depth {traits['plant_depth']:.3f} m")
    elif "error" in traits:
        lines.append(f"  traits: {traits['error']}")
    return "\n".join(lines)
