"""``phenomvs align A B``: register cloud A onto cloud B (automatic, or from manual pairs)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(commands) -> None:
    align = commands.add_parser(
        "align", help="register one cloud onto another (FPFH + RANSAC, then ICP; or from point pairs)",
        description="Move cloud A onto cloud B: global feature registration then point-to-plane ICP, or "
                    "three or more manual correspondences (--pairs) then ICP. Prints the fitness (fraction of "
                    "A's points within the inlier distance of B), the inlier RMSE and the 4x4 transform.")
    align.add_argument("source", type=Path, metavar="A", help="cloud to move (.ply, .pcd, .xyz/.txt/.csv, .las)")
    align.add_argument("target", type=Path, metavar="B", help="cloud that stays (same formats)")
    align.add_argument("--pairs", type=Path, metavar="FILE",
                       help="correspondences A -> B, one a line: x_a y_a z_a x_b y_b z_b (spaces or commas, "
                            "'#' comments); at least 3")
    align.add_argument("--out", type=Path, metavar="ALIGNED.ply", help="write A moved into B's frame")
    align.add_argument("--json", action="store_true", help="print the registration as JSON")
    align.add_argument("--voxel", type=float, metavar="M",
                       help="feature voxel in metres (default: from the clouds' size and spacing)")
    align.add_argument("--scale", action="store_true", help="also estimate a scale factor (similarity transform)")
    align.add_argument("--min-fitness", type=float, default=None, metavar="F",
                       help="fitness below which the registration is reported as failed (default 0.3)")
    align.set_defaults(run=run_align)


def run_align(args: argparse.Namespace) -> int:
    from phenomvs.cloud.io import read_cloud, write_cloud
    from phenomvs.cloud.register import MIN_FITNESS, read_pairs, register_clouds

    pairs = None if args.pairs is None else read_pairs(args.pairs)
    source = read_cloud(args.source)
    target = read_cloud(args.target)
    registration = register_clouds(
        source, target, voxel=args.voxel, pairs=pairs, with_scale=args.scale,
        min_fitness=MIN_FITNESS if args.min_fitness is None else args.min_fitness)
    if args.out is not None:
        finite = source.select(source.finite_mask())
        write_cloud(args.out, finite.transformed(registration.transform))
    if args.json:
        print(json.dumps(registration.as_dict(), indent=2))
        return 0
    print(f"method       {registration.method}")
    print(f"fitness      {registration.fitness:.3f}  (of A's points within {1000 * registration.threshold:.2f} mm "
          f"of B)")
    print(f"inlier RMSE  {1000 * registration.inlier_rmse:.3f} mm")
    if registration.pairs_rmse is not None:
        print(f"pairs RMSE   {1000 * registration.pairs_rmse:.3f} mm")
    if args.scale:
        print(f"scale        {registration.scale:.6f}")
    print("transform (A -> B):")
    for row in registration.transform:
        print("  " + " ".join(f"{value: .9f}" for value in row))
    if args.out is not None:
        print(f"wrote {args.out}")
    return 0
