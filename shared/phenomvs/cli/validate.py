"""``phenomvs validate`` and ``phenomvs validate-cloud``: the paper's accuracy evaluation.

``phenomvs validate MANUAL COMPUTED [--tolerance-days 1] [--png scatter.png] [--json]``
    Manual measurements against computed observations, both in the observation format
    (CSV or JSON: ``plant``, ``captured_at`` or ``date``, ``trait``, ``value``, ``unit``; see
    :mod:`phenomvs.growth.observations`). A COMPUTED JSON may also be a list of
    ``{"plant", "captured_at", "result"}`` with a TRAITS.md result object each. Each manual
    value pairs with the computed value of its plant and trait nearest in time within the
    tolerance (calendar days). Per trait: R², MAPE (%), MAE, RMSE (TRAITS.md), and the
    Bland–Altman bias with 95 % limits of agreement; the PNG plots computed against
    measured with the 1:1 line.

``phenomvs validate-cloud REFERENCE CLOUD [--transform T] [--pairs P] [--voxel M] [--json]``
    A reference scan (LiDAR, structured light) against a capture's cloud, both metric:
    the capture is registered onto the reference (FPFH + RANSAC + ICP, or the manual
    ``--pairs`` file of :func:`phenomvs.cloud.register.read_pairs`, or a known 4 x 4
    ``--transform`` as JSON or whitespace text), then the Hausdorff distance (TRAITS.md),
    the Chamfer distance and the F-score at 5 and 10 mm.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from phenomvs.cli.env import print_json
from phenomvs.errors import PhenoMVSError


def register(commands) -> None:
    v = commands.add_parser("validate", help="computed traits against manual measurements (R², MAPE, Bland–Altman)",
                            description="Match manual measurements to computed observations and report R², MAPE, "
                                        "MAE, RMSE and the Bland–Altman agreement per trait.")
    v.add_argument("manual", type=Path, metavar="MANUAL", help="manual measurements, CSV or JSON")
    v.add_argument("computed", type=Path, metavar="COMPUTED", help="computed observations, CSV or JSON")
    v.add_argument("--tolerance-days", type=float, default=1.0, metavar="D",
                   help="largest gap between a capture and its hand measurement, calendar days (default 1)")
    v.add_argument("--timezone", metavar="TZ", help="zone of times given without an offset")
    v.add_argument("--png", type=Path, metavar="FILE", help="write computed against measured per trait")
    v.add_argument("--json", action="store_true", help="print the report (statistics and pairs) as JSON")
    v.set_defaults(run=run_validate)

    c = commands.add_parser("validate-cloud", help="a capture's cloud against a reference scan (Hausdorff, F-score)",
                            description="Register a capture's cloud onto a reference scan and report the Hausdorff "
                                        "and Chamfer distances and the F-score at 5 and 10 mm.")
    c.add_argument("reference", type=Path, metavar="REFERENCE", help="reference cloud (LiDAR, structured light)")
    c.add_argument("cloud", type=Path, metavar="CLOUD", help="the capture's cloud")
    c.add_argument("--transform", type=Path, metavar="FILE",
                   help="known 4x4 transform CLOUD -> REFERENCE (JSON or text); skips registration")
    c.add_argument("--pairs", type=Path, metavar="FILE", help="manual correspondences CLOUD -> REFERENCE")
    c.add_argument("--voxel", type=float, metavar="M", help="registration voxel, metres (default from the clouds)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(run=run_validate_cloud)


def load_computed(path: Path, timezone: str | None):
    """Computed observations: the observation format, or JSON ``[{"plant", "captured_at", "result"}]``."""
    from phenomvs.growth import parse_observations
    from phenomvs.growth.observations import observations_from_result

    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise PhenoMVSError(f"cannot read {path}: {exc}") from None
        if isinstance(data, list) and data and isinstance(data[0], dict) and "result" in data[0]:
            records = []
            for item in data:
                if not isinstance(item, dict) or not isinstance(item.get("result"), dict):
                    raise PhenoMVSError(f"{path}: every entry needs plant, captured_at and a result object")
                records += observations_from_result(str(item.get("plant", "")), str(item.get("captured_at", "")),
                                                    item["result"])
            return parse_observations(records, timezone=timezone, name=str(path))
    return parse_observations(path, timezone=timezone)


def run_validate(args: argparse.Namespace) -> int:
    from phenomvs.growth import parse_observations
    from phenomvs.growth.validate import scatter_png, validation_report
    from phenomvs.report import table

    manual = parse_observations(args.manual, timezone=args.timezone)
    computed = load_computed(args.computed, args.timezone)
    report = validation_report(manual, computed, args.tolerance_days)
    if args.png is not None:
        scatter_png(report, args.png)
    if args.json:
        print_json(report)
        return 0
    rows = []
    for trait, s in report["traits"].items():
        ba = s["bland_altman"]
        rows.append([trait, s["unit"], s["n"], _f(s["r2"], 4), _f(s["mape"], 2), _g(s["mae"]), _g(s["rmse"]),
                     _g(ba["bias"]), f"{_g(ba['loa_low'])} .. {_g(ba['loa_high'])}"])
    print(table(rows, ["trait", "unit", "n", "R²", "MAPE %", "MAE", "RMSE", "bias", "95 % limits"],
                right=[2, 3, 4, 5, 6, 7]))
    if report["unmatched"]:
        print(f"{len(report['unmatched'])} manual measurement(s) unmatched, e.g. "
              f"{report['unmatched'][0]['plant']} {report['unmatched'][0]['trait']}: {report['unmatched'][0]['reason']}")
    if args.png is not None:
        print(f"wrote {args.png}")
    return 0


def run_validate_cloud(args: argparse.Namespace) -> int:
    from phenomvs.cloud.io import read_cloud
    from phenomvs.growth.validate import validate_cloud

    transform = _read_transform(args.transform) if args.transform else None
    pairs = None
    if args.pairs is not None:
        from phenomvs.cloud.register import read_pairs

        pairs = read_pairs(args.pairs)
    result = validate_cloud(read_cloud(args.reference), read_cloud(args.cloud), transform=transform, pairs=pairs,
                            voxel=args.voxel)
    if args.json:
        print_json(result)
        return 0
    reg = result["registration"]
    how = "given transform" if reg["method"] == "given" else \
        f"{reg['method']}, fitness {reg['fitness']:.3f}, inlier RMSE {1000 * reg['inlier_rmse']:.2f} mm"
    print(f"registration: {how}")
    print(f"points: reference {result['points_reference']}, cloud {result['points_cloud']}")
    print(f"Hausdorff {1000 * result['hausdorff']:.2f} mm, Chamfer {1000 * result['chamfer']:.2f} mm")
    for key, f in result["f_score"].items():
        print(f"F-score at {key}: {f:.4f} (precision {result['precision'][key]:.4f}, "
              f"recall {result['recall'][key]:.4f})")
    return 0


def _read_transform(path: Path):
    import numpy as np

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PhenoMVSError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
        if isinstance(data, dict):
            data = data.get("transform", data)
        matrix = np.asarray(data, dtype=np.float64)
    except (json.JSONDecodeError, ValueError, TypeError):
        try:
            matrix = np.loadtxt(path, delimiter=None, comments="#", dtype=np.float64)
        except ValueError:
            raise PhenoMVSError(f"{path}: a transform is 16 numbers (4 x 4), as JSON or text") from None
    if matrix.size != 16 or not np.all(np.isfinite(matrix)):
        raise PhenoMVSError(f"{path}: a transform is 16 finite numbers (4 x 4), got {matrix.size}")
    return matrix.reshape(4, 4)


def _f(value, digits: int) -> str:
    return "—" if value is None or value != value else f"{value:.{digits}f}"


def _g(value) -> str:
    return "—" if value is None or value != value else f"{value:.4g}"
