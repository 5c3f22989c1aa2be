"""The ``phenomvs`` command line.

``phenomvs traits CLOUD``   measure a metric plant cloud in any pose
``phenomvs synth OUT_DIR``  write digital-twin plants: clouds, meshes, truth
``phenomvs demo``           a twin measured against its true traits (``make run``)

Bad input ends in a one-line ``phenomvs: error: ...`` and exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phenomvs import __version__
from phenomvs.errors import PhenoMVSError


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except PhenoMVSError as exc:
        print(f"phenomvs: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # cannot write --out, a folder where a file should be ...
        print(f"phenomvs: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        print("phenomvs: error: Open3D needs the system library libusb-1.0 "
              "(Debian/Ubuntu: apt-get install libusb-1.0-0)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("phenomvs: interrupted", file=sys.stderr)
        return 130


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phenomvs", description="3D plant phenotyping from point clouds and photos.")
    parser.add_argument("--version", action="version", version=f"phenomvs {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
    traits.set_defaults(run=_run_traits)

    synth = commands.add_parser("synth", help="write digital-twin plants with ground truth",
                                description="Write parametric tomato plants: cloud (PLY), labelled mesh (PLY), truth (JSON).")
    synth.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    synth.add_argument("--plants", type=_positive_int, default=1, metavar="N")
    synth.add_argument("--stage", type=_stage, default=4, metavar="S", help="growth stage 1 (seedling) .. 7 (fruiting)")
    synth.add_argument("--seed", type=int, default=0, metavar="K")
    synth.add_argument("--points", type=_positive_int, default=200_000, metavar="P", help="points per cloud")
    synth.set_defaults(run=_run_synth)

    demo = commands.add_parser("demo", help="measure twins against their true traits",
                               description="Generate digital-twin plants, measure them, print measured against true traits.")
    demo.add_argument("--stages", type=_stage, nargs="+", default=[2, 4, 7], metavar="S")
    demo.add_argument("--seed", type=int, default=1, metavar="K")
    demo.add_argument("--points", type=_positive_int, default=300_000, metavar="P")
    demo.set_defaults(run=_run_demo)
    return parser


# --------------------------------------------------------------- commands


def _run_traits(args: argparse.Namespace) -> int:
    from phenomvs.cloud.io import read_cloud
    from phenomvs.pipeline import MeasureOptions, measure_plant
    from phenomvs.report import dumps, trait_table

    options = MeasureOptions(up=_parse_up(args.up), labels_field=args.labels)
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


def _run_synth(args: argparse.Namespace) -> int:
    from phenomvs.synth import write_twins

    paths = write_twins(args.out_dir, plants=args.plants, stage=args.stage, seed=args.seed, n_points=args.points)
    for path in paths:
        print(path)
    return 0


def _run_demo(args: argparse.Namespace) -> int:
    from phenomvs.demo import run_demo

    print(run_demo(stages=args.stages, seed=args.seed, n_points=args.points))
    return 0


# ---------------------------------------------------------------- parsing


def _parse_up(text: str) -> tuple[float, float, float] | None:
    if text.strip().lower() == "auto":
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise PhenoMVSError(f"--up must be 'auto' or three numbers X,Y,Z, got {text!r}") from None
    if len(values) != 3 or not any(values) or not all(map(_finite, values)):
        raise PhenoMVSError(f"--up must be a non-zero direction X,Y,Z, got {text!r}")
    return values  # type: ignore[return-value]


def _finite(value: float) -> bool:
    return value == value and abs(value) != float("inf")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _stage(text: str) -> int:
    value = _positive_int(text)
    if value > 7:
        raise argparse.ArgumentTypeError(f"growth stages run from 1 to 7, got {value}")
    return value


if __name__ == "__main__":
    sys.exit(main())
