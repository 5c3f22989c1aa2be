"""``phenomvs demo``: digital twins measured against their true traits (``make run``)."""

from __future__ import annotations

import argparse

from phenomvs.cli.args import positive_int, stage


def register(commands) -> None:
    demo = commands.add_parser("demo", help="measure twins against their true traits",
                               description="Generate digital-twin plants, measure them, print measured against "
                                           "true traits.")
    demo.add_argument("--stages", type=stage, nargs="+", default=[2, 4, 7], metavar="S")
    demo.add_argument("--seed", type=int, default=1, metavar="K")
    demo.add_argument("--points", type=positive_int, default=300_000, metavar="P")
    demo.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from phenomvs.demo import run_demo as demo

    print(demo(stages=args.stages, seed=args.seed, n_points=args.points))
    return 0
