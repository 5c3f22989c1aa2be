"""``phenomvs growth series|fit|compare|synth``: growth curves of observed plants, and group comparisons.

Inputs
------
``OBSERVATIONS`` (CSV or JSON, :mod:`phenomvs.growth.observations`), what the service stores::

    plant,captured_at,trait,value,unit
    1-1,2024-03-04T10:00:00Z,plant_height,0.21,m
    1-1,2024-03-11T10:00:00Z,plant_height,34.5,cm

``trait`` is a scalar key of TRAITS.md; units convert to SI (cm -> m ...), an empty unit is SI.
``YIELD`` (``--yield``): ``plant,fruit_count,fruit_weight[g]`` (or the observation form with
traits ``fruit_count`` and ``fruit_weight``; dates optional, several harvests are summed).

Commands
--------
- ``phenomvs growth series OBS [--trait T] [--plant P]``: each plant's captures, days since the
  first capture of the cohort, and the absolute (unit/day) and relative (1/day) growth rate
  since the previous capture.
- ``phenomvs growth fit OBS [--trait T] [--model auto|logistic|gompertz] [--png F]``: a growth
  curve per plant with parameters K (unit), r (1/day), t0 (day) and their standard errors,
  R² and AICc; ``auto`` keeps the lower AICc. Fewer than 5 captures: refused, with the reason.
- ``phenomvs growth compare OBS --layout L --readings R --variable light [--split median|NUMBER]
  [--trait T] [--test welch|mannwhitney] [--yield Y] [--png F]``: plants split by the variable
  (from the map at each plant) into high and low, the mean curve of each, the difference,
  Welch's t (or Mann–Whitney U) on the final value and on the mean rate, the Pearson and
  Spearman correlations of each with every variable, and the yields compared the same way.
- ``phenomvs growth synth OUT_DIR --layout L --plants CODES [--twins]``: observations,
  manual measurements and yields of plants of the synthetic greenhouse that grow with
  its light (``--twins``: digital twins measured by the 3D pipeline, minutes).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from phenomvs.cli.args import positive_int
from phenomvs.cli.env import add_map_args, build_map, codes_list, load_inputs, print_json, window
from phenomvs.errors import PhenoMVSError


def register(commands) -> None:
    growth = commands.add_parser("growth", help="growth series, curves and group comparisons of observations",
                                 description="Growth of observed plants: series, rates, logistic/Gompertz curves, "
                                             "and comparisons of groups split by the environment.")
    sub = growth.add_subparsers(dest="growth_command", required=True, metavar="SUBCOMMAND")

    s = sub.add_parser("series", help="time series and growth rates per plant")
    add_observation_args(s)
    s.add_argument("--json", action="store_true")
    s.set_defaults(run=run_series)

    f = sub.add_parser("fit", help="logistic / Gompertz curve per plant")
    add_observation_args(f)
    f.add_argument("--model", choices=("auto", "logistic", "gompertz"), default="auto",
                   help="auto: both, the lower AICc kept (default)")
    f.add_argument("--png", type=Path, metavar="FILE", help="write captures and fitted curves")
    f.add_argument("--json", action="store_true")
    f.set_defaults(run=run_fit)

    c = sub.add_parser("compare", help="high against low groups of an environmental variable",
                       description="Split plants by an environmental variable and compare their growth and yield.")
    c.add_argument("observations", type=Path, metavar="OBSERVATIONS")
    c.add_argument("--readings", type=Path, required=True, metavar="FILE", help="sensor readings, CSV or JSON")
    c.add_argument("--layout", type=Path, required=True, metavar="FILE")
    c.add_argument("--timezone", metavar="TZ", help="zone of times given without an offset")
    c.add_argument("--start", metavar="TIME", help="readings window start (default: first reading)")
    c.add_argument("--end", metavar="TIME", help="readings window end")
    c.add_argument("--variable", required=True, metavar="NAME", help="the variable that splits the plants")
    c.add_argument("--split", default="median", metavar="median|NUMBER",
                   help="median (default), or a threshold in the variable's unit (high = at or above)")
    c.add_argument("--trait", default="plant_height", metavar="KEY")
    c.add_argument("--test", choices=("welch", "mannwhitney"), default="welch")
    c.add_argument("--yield", dest="yields", type=Path, metavar="FILE", help="yield records to compare too")
    add_map_args(c)
    c.add_argument("--png", type=Path, metavar="FILE", help="write the curves and the group means")
    c.add_argument("--json", action="store_true")
    c.set_defaults(run=run_compare)

    y = sub.add_parser("synth", help="observations of synthetic plants that grow with the greenhouse's light",
                       description="Write observations.csv, manual.csv and yield.csv for plants of the synthetic "
                                   "greenhouse (phenomvs env synth).")
    y.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    y.add_argument("--layout", type=Path, required=True, metavar="FILE")
    y.add_argument("--plants", required=True, metavar="CODES", help="plant codes, e.g. 1-1,6-12")
    y.add_argument("--captures", type=positive_int, default=7, help="weekly captures (default 7)")
    y.add_argument("--seed", type=int, default=0)
    y.add_argument("--twins", action="store_true",
                   help="measure digital twins with the 3D pipeline instead of the parametric model (minutes)")
    y.add_argument("--points", type=positive_int, default=30_000, help="points per twin cloud (default 30000)")
    y.set_defaults(run=run_synth)


def add_observation_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("observations", type=Path, metavar="OBSERVATIONS", help="CSV or JSON observations")
    parser.add_argument("--trait", default="plant_height", metavar="KEY", help="trait key (default plant_height)")
    parser.add_argument("--plant", action="append", metavar="CODE", help="only this plant (repeatable)")
    parser.add_argument("--timezone", metavar="TZ", help="zone of times given without an offset")


def _observations(args: argparse.Namespace):
    from phenomvs.growth import parse_observations

    obs = parse_observations(args.observations, timezone=args.timezone)
    if args.trait not in set(obs.trait.tolist()):
        raise PhenoMVSError(f"no observations of {args.trait}; the file has {', '.join(obs.traits())}")
    if getattr(args, "plant", None):
        unknown = [p for p in args.plant if p not in set(obs.plant.tolist())]
        if unknown:
            raise PhenoMVSError(f"no observations of plant {', '.join(unknown)}")
        obs = obs.subset(plants=args.plant)
    return obs


def run_series(args: argparse.Namespace) -> int:
    from phenomvs.growth.curves import cohort_series
    from phenomvs.growth.observations import OBSERVABLE
    from phenomvs.report import table

    obs = _observations(args)
    series = cohort_series(obs, args.trait)
    unit = OBSERVABLE[args.trait]
    if args.json:
        print_json({**series, "unit": unit})
        return 0
    rows = []
    for plant, s in series["plants"].items():
        for i, (stamp, day, value) in enumerate(zip(s["captured_at"], s["days"], s["values"])):
            absolute = s["rates"]["absolute"][i - 1] if i else None
            relative = s["rates"]["relative"][i - 1] if i else None
            rows.append([plant, stamp, f"{day:.1f}", f"{value:.4g}", "" if absolute is None else f"{absolute:.4g}",
                         "" if relative is None or relative != relative else f"{relative:.4f}"])
    print(table(rows, ["plant", "captured_at", "day", f"{args.trait} ({unit})", f"rate ({unit}/day)",
                       "relative (1/day)"], right=[2, 3, 4, 5]))
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from phenomvs.growth.curves import fit_cohort
    from phenomvs.growth.figures import growth_png
    from phenomvs.growth.observations import OBSERVABLE
    from phenomvs.report import table

    obs = _observations(args)
    fits = fit_cohort(obs, args.trait, args.model)
    if args.png is not None:
        growth_png(obs.subset(traits=[args.trait]), args.trait, fits, path=args.png)
    if args.json:
        print_json({"trait": args.trait, "unit": OBSERVABLE[args.trait], "time": "days since the first capture",
                    "plants": {p: f.as_dict() for p, f in fits.items()}})
        return 0
    unit = OBSERVABLE[args.trait]
    rows = []
    for plant, fit in fits.items():
        c = fit.chosen
        if c is None:
            rows.append([plant, "—", "", "", "", "", "", fit.reason])
            continue
        p, e = c.params, c.errors
        rows.append([plant, c.model, f"{p['K']:.4g} ± {e['K']:.2g}", f"{p['r']:.4f} ± {e['r']:.2g}",
                     f"{p['t0']:.2f} ± {e['t0']:.2g}", f"{c.r2:.4f}", f"{c.aicc:.2f}", ""])
    print(table(rows, ["plant", "model", f"K ({unit})", "r (1/day)", "t0 (day)", "R²", "AICc", "note"],
                right=[5, 6]))
    if args.png is not None:
        print(f"wrote {args.png}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from phenomvs.growth import parse_observations, parse_yield
    from phenomvs.growth.compare import compare, placed_plants
    from phenomvs.growth.curves import fit_cohort
    from phenomvs.growth.figures import growth_png
    from phenomvs.growth.maps import plant_environment
    from phenomvs.growth.observations import OBSERVABLE
    from phenomvs.report import table

    obs = parse_observations(args.observations, timezone=args.timezone)
    layout, readings = load_inputs(args)
    start, end = window(args)
    obs, skipped = placed_plants(obs, layout.codes())
    if args.variable not in readings.units:
        raise PhenoMVSError(f"no readings of {args.variable}; the readings have {', '.join(readings.variables())}")
    maps = [build_map(readings, layout, v, args, start, end) for v in readings.variables()]
    environment = plant_environment(maps)
    yields = parse_yield(args.yields, timezone=args.timezone) if args.yields else None
    split = args.split if args.split.strip().lower() == "median" else _number(args.split)
    result = compare(obs, environment, args.variable, args.trait, split=split, test=args.test, yields=yields)
    result["units"] = {**{v: readings.units[v] for v in readings.variables()}, args.trait: OBSERVABLE[args.trait]}
    result["skipped"] = skipped
    if args.png is not None:
        growth_png(obs.subset(traits=[args.trait]), args.trait, fit_cohort(obs, args.trait), comparison=result,
                   path=args.png)
    if args.json:
        print_json(result)
        return 0
    unit = OBSERVABLE[args.trait]
    g = result["groups"]
    vunit = readings.units[args.variable]
    print(f"{args.variable} split at {g['threshold']:.4g} {vunit} ({g['rule']}): high {', '.join(g['high'])}; "
          f"low {', '.join(g['low'])}" + (f"; on the median: {', '.join(g['left_out'])}" if g["left_out"] else ""))
    if skipped:
        print(f"skipped (not in the layout): {', '.join(s['plant'] for s in skipped)}")
    curves = result["curves"]
    rows = [[f"{day:.0f}", _fmt(h), _fmt(lo), _fmt(diff), _fmt(t["p"])]
            for day, h, lo, diff, t in zip(curves["days"], curves["high"]["mean"], curves["low"]["mean"],
                                           curves["difference"], curves["tests"])]
    print(table(rows, ["day", f"high mean ({unit})", f"low mean ({unit})", "difference", "p"], right=[0, 1, 2, 3, 4]))
    print()
    rows = []
    for name, label in (("final", f"final {args.trait} ({unit})"), ("rate", f"mean rate ({unit}/day)")):
        r = result[name]
        rows.append([label, _fmt(r["mean_high"]), _fmt(r["mean_low"]), _fmt(r["difference"]), _fmt(r["statistic"]),
                     _fmt(r["p"])])
    for key, y in (result.get("yield") or {}).items():
        r = y["test"]
        rows.append([f"{key} ({OBSERVABLE[key]})", _fmt(r["mean_high"]), _fmt(r["mean_low"]), _fmt(r["difference"]),
                     _fmt(r["statistic"]), _fmt(r["p"])])
    print(table(rows, ["compared", "high", "low", "difference", args.test, "p"], right=[1, 2, 3, 4, 5]))
    print()
    rows = []
    for name in ("final", "rate"):
        for var, c in result["correlations"][name].items():
            rows.append([f"{name} {args.trait}", var, c["n"], _fmt(c["pearson_r"]), _fmt(c["pearson_p"]),
                         _fmt(c["spearman_rho"]), _fmt(c["spearman_p"])])
    for key, y in (result.get("yield") or {}).items():
        for var, c in y["correlations"].items():
            rows.append([key, var, c["n"], _fmt(c["pearson_r"]), _fmt(c["pearson_p"]), _fmt(c["spearman_rho"]),
                         _fmt(c["spearman_p"])])
    print(table(rows, ["metric", "variable", "n", "pearson r", "p", "spearman rho", "p"], right=[2, 3, 4, 5, 6]))
    if args.png is not None:
        print(f"wrote {args.png}")
    return 0


def run_synth(args: argparse.Namespace) -> int:
    from phenomvs.growth import load_layout
    from phenomvs.growth import synth_climate as sc

    layout = load_layout(args.layout)
    codes = codes_list(args.plants)
    for code in codes:
        layout.position(code)
    if args.twins:
        if args.captures > 7:
            raise PhenoMVSError("twins grow through 7 stages: --captures 7 at most with --twins")
        computed, manual = sc.twin_cohort(layout, codes, args.captures, seed=args.seed, n_points=args.points,
                                          progress=lambda code, stage: print(f"measuring {code} stage {stage}",
                                                                             flush=True))
    else:
        computed = sc.cohort_observations(layout, codes, args.captures, seed=args.seed)
        manual = sc.manual_measurements(layout, codes, args.captures, seed=args.seed + 1)
    yields = sc.yield_records(layout, codes, seed=args.seed + 2)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for name, records in (("observations.csv", computed), ("manual.csv", manual), ("yield.csv", yields)):
        path = args.out_dir / name
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(records[0]))
            writer.writeheader()
            for r in records:
                writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        print(path)
    return 0


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise PhenoMVSError(f"--split must be 'median' or a number, got {text!r}") from None


def _fmt(value) -> str:
    if value is None or value != value:
        return "—"
    if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e5):
        return f"{value:.3g}"
    return f"{value:.4g}"
