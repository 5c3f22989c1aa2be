"""``phenomvs markers``: print a sheet of ArUco markers for scale and ground, or find markers in photos."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from phenomvs.cli.args import positive_int


def _size_mm(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of millimetres: {text!r}") from None
    if not 10.0 <= value <= 150.0:
        raise argparse.ArgumentTypeError(f"marker size must be 10 to 150 mm, got {value:g}")
    return value


def _marker_id(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a marker id: {text!r}") from None


def register(commands) -> None:
    markers = commands.add_parser(
        "markers", help="print an A4 sheet of ArUco markers (DICT_4X4_50) to place beside the plant",
        description="Write a printable A4 PNG of ArUco markers (DICT_4X4_50) of a known size, labelled, with a "
                    "10 cm scale bar to check the print. Place at least four flat on the ground around the pot: "
                    "their size gives the reconstruction its scale, their plane the ground. With --detect, "
                    "find the markers in photos instead and print their corners as JSON.")
    markers.add_argument("--out", type=Path, metavar="SHEET.png", help="the sheet to write")
    markers.add_argument("--size-mm", type=_size_mm, default=40.0, metavar="MM",
                         help="side of each marker's black square (default 40)")
    markers.add_argument("--ids", type=_marker_id, nargs="+", metavar="ID",
                         help="marker ids to print (default: as many from 0 as fit the page)")
    markers.add_argument("--dpi", type=positive_int, default=300, metavar="DPI", help="print resolution (default 300)")
    markers.add_argument("--detect", type=Path, nargs="+", metavar="PHOTO",
                         help="find markers in these photos; prints {photo: {id: 4 corners (x, y) in pixels, "
                              "pixel centres at +0.5}}")
    markers.set_defaults(run=run_markers)


def run_markers(args: argparse.Namespace) -> int:
    from phenomvs.errors import PhenoMVSError
    from phenomvs.markers import detect_markers, marker_sheet

    if args.detect:
        import cv2

        found = {}
        for photo in args.detect:
            image = cv2.imread(str(photo), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
            if image is None:
                raise PhenoMVSError(f"{photo}: not a readable image")
            found[str(photo)] = {str(k): v.round(3).tolist() for k, v in sorted(detect_markers(image).items())}
        print(json.dumps(found, indent=1))
        return 0
    if args.out is None:
        raise PhenoMVSError("give --out SHEET.png to write a marker sheet (or --detect PHOTO ... to find markers)")
    path = marker_sheet(args.out, size_mm=args.size_mm, ids=args.ids, dpi=args.dpi)
    print(path)
    return 0
