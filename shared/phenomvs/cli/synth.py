"""``phenomvs synth OUT_DIR``: write digital-twin plants (cloud, labelled mesh, truth) and their photo captures."""

from __future__ import annotations

import argparse
from pathlib import Path

from phenomvs.cli.args import positive_int, stage


def _marker_mm(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of millimetres: {text!r}") from None
    if not 5.0 <= value <= 500.0:
        raise argparse.ArgumentTypeError(f"marker size must be 5 to 500 mm, got {value:g}")
    return value


def _ring_count(text: str) -> int:
    value = positive_int(text)
    if value > 2:
        raise argparse.ArgumentTypeError(f"automatic framing makes 1 or 2 rings, got {value}")
    return value


def register(commands) -> None:
    synth = commands.add_parser("synth", help="write digital-twin plants with ground truth",
                                description="Write parametric tomato plants: cloud (PLY), labelled mesh (PLY), "
                                            "truth (JSON). With --photos, also a photo capture of each plant "
                                            "(JPEGs with EXIF, true cameras, ArUco markers, true mesh) in "
                                            "plant_NNN_photos/.")
    synth.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    synth.add_argument("--plants", type=positive_int, default=1, metavar="N")
    synth.add_argument("--stage", type=stage, default=4, metavar="S", help="growth stage 1 (seedling) .. 7 (fruiting)")
    synth.add_argument("--seed", type=int, default=0, metavar="K")
    synth.add_argument("--points", type=positive_int, default=200_000, metavar="P", help="points per cloud")
    photos = synth.add_argument_group("photo captures")
    photos.add_argument("--photos", action="store_true", help="also render a photo capture of each plant")
    photos.add_argument("--photos-only", action="store_true", help="render the captures instead of the clouds")
    photos.add_argument("--photo-count", type=positive_int, default=100, metavar="N",
                        help="photos per plant, split over the rings (default 100)")
    photos.add_argument("--photo-width", type=positive_int, default=1600, metavar="PX",
                        help="image width, 4:3 (default 1600)")
    photos.add_argument("--rings", type=_ring_count, default=2, metavar="R",
                        help="camera rings: 1, or 2 (lower and upper, default)")
    photos.add_argument("--focal-35mm", type=positive_int, default=28, metavar="MM",
                        help="35 mm-equivalent focal length (default 28: 64 degrees across)")
    photos.add_argument("--marker-size-mm", type=_marker_mm, default=40.0, metavar="MM",
                        help="side of the ArUco markers on the floor (default 40)")
    photos.add_argument("--markers", type=int, default=8, metavar="K",
                        help="how many markers (ids 0..K-1; 0 for none, else at least 4; default 8)")
    synth.set_defaults(run=run_synth)


def run_synth(args: argparse.Namespace) -> int:
    from phenomvs.synth import make_twin, plant_seed, write_twins

    if not args.photos_only:
        for path in write_twins(args.out_dir, plants=args.plants, stage=args.stage, seed=args.seed,
                                n_points=args.points):
            print(path)
    if not (args.photos or args.photos_only):
        return 0
    from phenomvs.synth.photos import CaptureSpec, render_capture

    spec = CaptureSpec(n_photos=args.photo_count, width=args.photo_width, ring_count=args.rings,
                       focal_35mm=args.focal_35mm, marker_size=args.marker_size_mm / 1000.0,
                       marker_ids=tuple(range(max(0, args.markers))))
    spec.validate()  # before growing any plant
    for index in range(args.plants):
        # The photos do not use the cloud: sample few points (the plant and its truth do not depend on them).
        twin = make_twin(args.stage, plant_seed(args.seed, index), n_points=1000)
        capture = render_capture(twin, Path(args.out_dir) / f"plant_{index:03d}_photos", spec)
        print(capture.out_dir)
    return 0
