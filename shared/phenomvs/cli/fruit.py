"""``phenomvs fruit A [B]``: traits of one picked fruit on a table; ``phenomvs synth-fruit OUT``: twin captures."""

from __future__ import annotations

import argparse
from pathlib import Path

from phenomvs.cli.args import positive_int


def register(commands) -> None:
    fruit = commands.add_parser(
        "fruit", help="measure a picked fruit from captures on a table (pedicle up, optionally pedicle to the front)",
        description="Fruit traits (volume, area, vertical and transverse diameter, shape index) from a metric cloud "
                    "of one fruit lying on a table with the pedicle up (A) and, optionally, a second capture with "
                    "the pedicle to the front (B), registered onto A automatically or from --pairs. With A alone "
                    "the hidden underside is completed from the fruit's symmetry.")
    fruit.add_argument("cloud_a", type=Path, metavar="CLOUD_A", help="capture with the pedicle up (.ply, .pcd, ...)")
    fruit.add_argument("cloud_b", type=Path, nargs="?", metavar="CLOUD_B",
                       help="capture with the pedicle to the front (optional)")
    fruit.add_argument("--pairs", type=Path, metavar="FILE",
                       help="three or more corresponding points B -> A (x_b y_b z_b x_a y_a z_a a line) replacing "
                            "the automatic registration")
    fruit.add_argument("--json", action="store_true", help="print the result object as JSON")
    fruit.add_argument("--out", type=Path, metavar="DIR",
                       help="write fruit.ply (fruit frame: z up the vertical axis, table at z = 0; field 'origin': "
                            "0 capture A, 1 capture B, 2 completion), fruit_mesh.ply, fruit.json and fruit.png")
    fruit.set_defaults(run=run_fruit)

    synth = commands.add_parser("synth-fruit", help="write twin fruit captures (pedicle up and to the front)",
                                description="Digital-twin fruits on a table: two captures each (PLY, with a 'part' "
                                            "field) and the exact truth (JSON).")
    synth.add_argument("out", type=Path, metavar="OUT", help="folder to write into")
    synth.add_argument("--fruits", type=positive_int, default=1, help="how many fruits (default 1)")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    synth.add_argument("--points", type=positive_int, default=12_000, help="fruit points per capture (default 12000)")
    synth.set_defaults(run=run_synth_fruit)


def run_fruit(args: argparse.Namespace) -> int:
    from phenomvs.cloud.io import read_cloud
    from phenomvs.cloud.register import read_pairs
    from phenomvs.fruit import measure_fruit
    from phenomvs.fruit.outputs import write_fruit_outputs
    from phenomvs.report import dumps

    pairs = None if args.pairs is None else read_pairs(args.pairs)
    cloud_a = read_cloud(args.cloud_a)
    cloud_b = None if args.cloud_b is None else read_cloud(args.cloud_b)
    names = (str(args.cloud_a), str(args.cloud_b))
    measurement = measure_fruit(cloud_a, cloud_b, pairs=pairs, names=names)
    if args.out is not None:
        write_fruit_outputs(args.out, measurement)
    print(dumps(measurement.result) if args.json else fruit_table(measurement.result))
    return 0


def fruit_table(result: dict) -> str:
    """A short human-readable table of a fruit result (mm, cm², cm³)."""
    def show(value, factor, unit, digits=1):
        return "null" if value is None else f"{value * factor:.{digits}f} {unit}"

    lines = [
        f"vertical_diameter    {show(result['vertical_diameter'], 1000, 'mm')}",
        f"transverse_diameter  {show(result['transverse_diameter'], 1000, 'mm')}",
        f"fruit_shape_index    {show(result['fruit_shape_index'], 1, '', 3)}",
        f"fruit_volume         {show(result['fruit_volume'], 1e6, 'cm³', 2)}",
        f"fruit_area           {show(result['fruit_area'], 1e4, 'cm²', 2)}",
    ]
    ellipsoid = result.get("ellipsoid")
    if ellipsoid:
        axes = " x ".join(f"{1000 * a:.1f}" for a in ellipsoid["axes"])
        lines.append(f"ellipsoid            {axes} mm, {ellipsoid['volume'] * 1e6:.2f} cm³")
    pedicle = result.get("pedicle")
    lines.append("pedicle              " + ("not found" if not pedicle else
                                          f"base at z = {1000 * pedicle['base'][2]:.1f} mm, "
                                          f"{1000 * pedicle['length']:.1f} mm long"))
    registration = result.get("registration")
    if registration:
        lines.append(f"registration         {registration['method']}: fitness {registration['fitness']:.3f}, "
                     f"inlier RMSE {1000 * registration['inlier_rmse']:.2f} mm")
    lines.append(f"captures             {result['captures']}, completion: {result['completion']['method']}")
    for warning in result["quality"]["warnings"]:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)


def run_synth_fruit(args: argparse.Namespace) -> int:
    from phenomvs.synth.fruit import CaptureOptions, write_fruit_twins

    written = write_fruit_twins(args.out, args.fruits, args.seed, CaptureOptions(fruit_points=args.points))
    print(f"wrote {len(written)} files to {args.out}")
    return 0
