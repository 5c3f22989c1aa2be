"""``phenomvs synth OUT_DIR``: write digital-twin plants (cloud, labelled mesh, truth)."""

from __future__ import annotations

import argparse
from pathlib import Path

from phenomvs.cli.args import positive_int, stage


def register(commands) -> None:
    synth = commands.add_parser("synth", help="write digital-twin plants with ground truth",
                                description="Write parametric tomato plants: cloud (PLY), labelled mesh (PLY), "
                                            "truth (JSON).")
    synth.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    synth.add_argument("--plants", type=positive_int, default=1, metavar="N")
    synth.add_argument("--stage", type=stage, default=4, metavar="S", help="growth stage 1 (seedling) .. 7 (fruiting)")
    synth.add_argument("--seed", type=int, default=0, metavar="K")
    synth.add_argument("--points", type=positive_int, default=200_000, metavar="P", help="points per cloud")
    synth.set_defaults(run=run_synth)


def run_synth(args: argparse.Namespace) -> int:
    from phenomvs.synth import write_twins

    paths = write_twins(args.out_dir, plants=args.plants, stage=args.stage, seed=args.seed, n_points=args.points)
    for path in paths:
        print(path)
    return 0
