"""``phenomvs traits CLOUD``: measure a metric plant cloud in any pose."""

from __future__ import annotations

import argparse
from pathlib import Path

from phenomvs.cli.args import parse_up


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
    from phenomvs.cloud.io import read_cloud
    from phenomvs.pipeline import MeasureOptions, measure_plant
    from phenomvs.report import dumps, trait_table

    options = MeasureOptions(up=parse_up(args.up), labels_field=args.labels)
    cloud = read_cloud(args.cloud)
    measurement = measure_plant(cloud, options)
    result = measurement.result
    if args.out is not None:
        _write_outputs(args.out, measurement)
    print(dumps(result) if args.json else trait_table(result))
    return 0


def _write_outputs(out: Path, measurement) -> None:
    """``--out``: the labelled plant, the result, the stem skeleton (JSON and PLY lines) and a picture."""
    from phenomvs.cloud.io import write_cloud, write_lines
    from phenomvs.labels import LABEL_FIELD
    from phenomvs.picture import plant_picture
    from phenomvs.report import dumps

    out.mkdir(parents=True, exist_ok=True)
    plant, stem, result = measurement.plant, measurement.stem, measurement.result
    write_cloud(out / "plant.ply", plant)
    (out / "traits.json").write_text(dumps(result) + "\n")
    axis = None if stem is None or stem.axis is None else stem.axis.points
    nodes = None if stem is None else stem.nodes
    if stem is not None:
        skeleton = {"stem_axis": [] if axis is None else axis, "nodes": nodes,
                    "skeleton": None if stem.skeleton is None else stem.skeleton.as_dict()}
        (out / "skeleton.json").write_text(dumps(skeleton) + "\n")
        if stem.skeleton is not None:
            write_lines(out / "skeleton.ply", stem.skeleton.nodes, stem.skeleton.edges)
    plant_picture(out / "plant.png", plant.points, plant.fields.get(LABEL_FIELD), stem_axis=axis, nodes=nodes,
                  title=f"height {result['plant_height']:.3f} m, {result.get('node_number') or 0} nodes")
