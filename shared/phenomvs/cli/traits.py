"""``phenomvs traits CLOUD``: measure a metric plant cloud in any pose."""

from __future__ import annotations

import argparse
from pathlib import Path

from phenomvs.cli.args import parse_up
from phenomvs.errors import PhenoMVSError


def register(commands) -> None:
    traits = commands.add_parser("traits", help="measure a plant cloud (metres, any pose)",
                                 description="Measure the traits of TRAITS.md from a metric plant point cloud.")
    traits.add_argument("cloud", type=Path, metavar="CLOUD", help="point cloud: .ply, .pcd, .xyz/.txt/.csv, .las/.laz")
    traits.add_argument("--json", action="store_true", help="print the result object as JSON")
    traits.add_argument("--up", default="auto", metavar="auto|X,Y,Z",
                        help="up direction in the cloud's frame; 'auto' finds it from the ground (default)")
    traits.add_argument("--labels", metavar="FIELD",
                        help="per-point field of organ classes (0 background, 1 stem, 2 leaf, 3 fruit, ...) "
                             "that replaces automatic isolation and segmentation (instances from an 'instance' "
                             "field when there is one)")
    traits.add_argument("--out", type=Path, metavar="DIR",
                        help="also write plant.ply (gravity frame, plant only, with organ labels), traits.json, "
                             "skeleton.json and skeleton.ply (the stem), and plant.png (a picture from two sides)")
    traits.set_defaults(run=run_traits)


def run_traits(args: argparse.Namespace) -> int:
    up = parse_up(args.up)
    if args.out is not None:
        check_out_folder(args.out)  # before anything is read or measured: a path that cannot be a folder fails at once

    from phenomvs.cloud.io import read_cloud
    from phenomvs.pipeline import MeasureOptions, measure_plant
    from phenomvs.pipeline.outputs import write_plant_outputs
    from phenomvs.report import dumps, trait_table

    options = MeasureOptions(up=up, labels_field=args.labels)
    cloud = read_cloud(args.cloud)
    measurement = measure_plant(cloud, options)
    result = measurement.result
    if args.out is not None:
        write_plant_outputs(args.out, measurement)
    print(dumps(result) if args.json else trait_table(result))
    return 0


def check_out_folder(out: Path) -> None:
    """Refuse an ``--out`` that cannot be made a folder: an existing file, or a path under one."""
    for path in (out, *out.parents):
        if path.exists():
            if not path.is_dir():
                where = "is a file" if path == out else f"is under {path}, a file"
                raise PhenoMVSError(f"--out {out} {where}, not a folder")
            return
