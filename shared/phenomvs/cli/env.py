"""``phenomvs env map|select|synth``: greenhouse environment maps and the choice of plants to follow.

Inputs
------
``LAYOUT`` (``--layout``, JSON or YAML)::

    {"rows": 6, "columns": 12, "row_spacing": 1.6, "plant_spacing": 0.5,
     "origin": [1.0, 1.0], "orientation_deg": 0,
     "landmarks": [{"name": "wet curtain", "kind": "wet_curtain", "points": [[0, 0], [0, 10]]},
                   {"name": "fan 1", "kind": "fan", "points": [[8.5, 3]]}]}

``READINGS`` (CSV or JSON, :mod:`phenomvs.growth.readings`): ``timestamp`` with an offset
(or ``--timezone``), a location (``row`` + ``column``, ``x`` + ``y`` metres, or ``plant``),
optional ``sensor``, and values either wide (``temperature[°C]``, ``humidity[%]``,
``light[lx]`` ... columns) or long (``variable``, ``value``, ``unit``). A bad upload is
refused whole, every bad line named.

Commands
--------
- ``phenomvs env map READINGS --layout L --variable light [--start T --end T] [--method idw|kriging|universal]
  [--png map.png] [--json]``: the variable over the greenhouse grid for the window (one value per
  sensor: ``--statistic`` of its readings), with the value at every plant and a leave-one-out error.
- ``phenomvs env select READINGS --layout L -k 8 [--variables light,temperature,humidity] [--png sel.png]
  [--json]``: k plants spanning the environmental range (greedy maximin on standardised
  variables), each with the reason.
- ``phenomvs env synth OUT_DIR``: a synthetic greenhouse (``layout.json``) and a week of its
  sensor readings (``readings.csv``) with a light gradient, for trying the commands.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from phenomvs.cli.args import positive_int
from phenomvs.errors import PhenoMVSError


def register(commands) -> None:
    env = commands.add_parser("env", help="greenhouse environment: maps, choice of plants, synthetic climate",
                              description="Greenhouse environment maps from sensor readings, and the choice of "
                                          "plants that span its range.")
    sub = env.add_subparsers(dest="env_command", required=True, metavar="SUBCOMMAND")

    m = sub.add_parser("map", help="a variable over the greenhouse for a time window (JSON grid, PNG)",
                       description="Interpolate one variable over the greenhouse grid for a time window.")
    add_readings_args(m)
    m.add_argument("--variable", required=True, metavar="NAME", help="e.g. light, temperature, humidity")
    add_map_args(m)
    m.add_argument("--png", type=Path, metavar="FILE", help="write the heat map")
    m.add_argument("--highlight", metavar="CODES", help="plant codes to ring on the map, e.g. 1-1,3-4")
    m.add_argument("--json", action="store_true", help="print the map (grid, plants, sensors) as JSON")
    m.set_defaults(run=run_map)

    s = sub.add_parser("select", help="choose k plants spanning the environmental range",
                       description="Choose k plants whose conditions differ most (greedy maximin over "
                                   "standardised variables), with the reason for each.")
    add_readings_args(s)
    s.add_argument("-k", type=positive_int, default=8, metavar="K", help="plants to choose (default 8, as the paper)")
    s.add_argument("--variables", metavar="A,B", help="variables to span (default: every variable in the readings)")
    s.add_argument("--exclude", metavar="CODES", help="plants not to choose, e.g. border plants 1-1,1-12")
    s.add_argument("--decorrelate", action="store_true",
                   help="Mahalanobis distance: variables with one cause (temperature and humidity from a wet "
                        "curtain) count once")
    add_map_args(s)
    s.add_argument("--png", type=Path, metavar="FILE", help="write the map of the first variable with the choice")
    s.add_argument("--json", action="store_true", help="print the choice as JSON")
    s.set_defaults(run=run_select)

    y = sub.add_parser("synth", help="write a synthetic greenhouse layout and a week of sensor readings",
                       description="Write layout.json and readings.csv of a synthetic fan-and-pad greenhouse "
                                   "with a light gradient (south bright, north shaded).")
    y.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    y.add_argument("--rows", type=positive_int, default=6)
    y.add_argument("--columns", type=positive_int, default=12)
    y.add_argument("--days", type=positive_int, default=7, help="days of hourly readings (default 7)")
    y.add_argument("--seed", type=int, default=0)
    y.set_defaults(run=run_synth)


# ----------------------------------------------------------------------------- shared with growth


def add_readings_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("readings", type=Path, metavar="READINGS", help="sensor readings, CSV or JSON")
    parser.add_argument("--layout", type=Path, required=True, metavar="FILE", help="greenhouse layout, JSON or YAML")
    parser.add_argument("--timezone", metavar="TZ",
                        help="zone of times given without an offset (e.g. Europe/Madrid, +01:00)")
    parser.add_argument("--start", metavar="TIME", help="window start, ISO time or date (default: first reading)")
    parser.add_argument("--end", metavar="TIME", help="window end, ISO time or date (a date: to its end)")


def add_map_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--method", choices=("idw", "kriging", "universal"), default="idw",
                        help="interpolation: idw (default), kriging (ordinary), universal (kriging with a linear "
                             "drift, for a gradient across the house)")
    parser.add_argument("--power", type=float, default=2.0, help="IDW power (default 2)")
    parser.add_argument("--neighbours", type=positive_int, metavar="N", help="IDW: nearest sensors used (default all)")
    parser.add_argument("--variogram", choices=("exponential", "spherical", "gaussian"), default="exponential",
                        help="kriging variogram model (default exponential)")
    parser.add_argument("--statistic", choices=("mean", "median", "min", "max"), default="mean",
                        help="one value per sensor over the window (default mean)")
    parser.add_argument("--resolution", type=float, metavar="M", help="grid step, metres (default: spacing / 4)")


def window(args: argparse.Namespace) -> tuple[float | None, float | None]:
    """``--start``/``--end`` as seconds UTC; a bare date ends at the end of that day; naive times in ``--timezone``
    (UTC when none is given: these are the user's own bounds)."""
    from phenomvs.growth.tables import parse_time, resolve_timezone

    tz = resolve_timezone(args.timezone or "UTC")
    bounds = []
    for name, text, day_end in (("--start", args.start, False), ("--end", args.end, True)):
        if text is None:
            bounds.append(None)
            continue
        try:
            bare_date = len(text.strip()) == 10
            value = parse_time(text, tz) + (86400.0 - 1e-3 if bare_date and day_end else 0.0)
        except ValueError as exc:
            raise PhenoMVSError(f"{name}: {exc}") from None
        bounds.append(value)
    if bounds[0] is not None and bounds[1] is not None and bounds[1] < bounds[0]:
        raise PhenoMVSError("--end is before --start")
    return bounds[0], bounds[1]


def load_inputs(args: argparse.Namespace):
    """The layout and the validated readings of ``args``."""
    from phenomvs.growth import load_layout, parse_readings

    layout = load_layout(args.layout)
    readings = parse_readings(args.readings, layout=layout, timezone=args.timezone)
    return layout, readings


def build_map(readings, layout, variable: str, args: argparse.Namespace, start=None, end=None):
    from phenomvs.growth.maps import environment_map

    return environment_map(readings, layout, variable, start=start, end=end, method=args.method,
                           resolution=args.resolution, statistic=args.statistic, power=args.power,
                           neighbours=args.neighbours, variogram=args.variogram)


def codes_list(text: str | None) -> list[str]:
    from phenomvs.growth.layout import parse_code, plant_code

    return [plant_code(*parse_code(c)) for c in text.split(",") if c.strip()] if text else []


def print_json(data) -> None:
    from phenomvs.report import dumps

    sys.stdout.write(dumps(data) + "\n")


# ----------------------------------------------------------------------------- commands


def run_map(args: argparse.Namespace) -> int:
    from phenomvs.growth.maps import map_png

    layout, readings = load_inputs(args)
    start, end = window(args)
    env_map = build_map(readings, layout, args.variable, args, start, end)
    highlight = codes_list(args.highlight)
    for code in highlight:
        layout.position(code)  # an unknown plant is an error before drawing
    if args.png is not None:
        map_png(env_map, layout, args.png, highlight=highlight or None)
    if args.json:
        print_json(env_map.as_dict())
        return 0
    d = env_map.as_dict()
    loo = d["leave_one_out"]
    print(f"{d['variable']} ({d['unit']}), {d['window']['statistic']} of {d['window']['start']} to "
          f"{d['window']['end']}, {len(d['sensors'])} sensors, {d['method']}")
    print(f"grid {len(d['x'])} x {len(d['y'])} cells, from {_num(d['range']['min'])} to {_num(d['range']['max'])} "
          f"{d['unit']}; leave-one-out RMSE {_num(loo['rmse'])} {d['unit']} (MAE {_num(loo['mae'])})")
    values = sorted(d["plants"].items(), key=lambda kv: kv[1])
    print(f"plants: lowest {values[0][0]} {_num(values[0][1])}, highest {values[-1][0]} {_num(values[-1][1])} "
          f"{d['unit']}")
    if args.png is not None:
        print(f"wrote {args.png}")
    return 0


def run_select(args: argparse.Namespace) -> int:
    from phenomvs.growth.maps import map_png, plant_environment
    from phenomvs.growth.selection import coverage, select_plants
    from phenomvs.report import table

    layout, readings = load_inputs(args)
    start, end = window(args)
    variables = [v.strip() for v in args.variables.split(",")] if args.variables else readings.variables()
    maps = [build_map(readings, layout, v, args, start, end) for v in variables]
    environment = plant_environment(maps)
    exclude = codes_list(args.exclude)
    choices = select_plants(environment, args.k, variables=variables, units=readings.units, exclude=exclude,
                            decorrelate=args.decorrelate)
    chosen = [c.code for c in choices]
    if args.png is not None:
        map_png(maps[0], layout, args.png, highlight=chosen,
                title=f"{maps[0].variable} and the {len(chosen)} plants chosen")
    spans = coverage(environment, chosen, variables)
    if args.json:
        print_json({"variables": variables, "units": {v: readings.units[v] for v in variables},
                    "window": maps[0].as_dict()["window"], "method": args.method,
                    "choices": [c.as_dict() for c in choices], "coverage": spans,
                    "environment": environment})
        return 0
    header = ["rank", "plant", *[f"{v} ({readings.units[v]})" for v in variables], "reason"]
    rows = [[c.rank, c.code, *[_num(c.values[v]) for v in variables], c.reason.split(":")[0]] for c in choices]
    print(table(rows, header, right=list(range(2, 2 + len(variables)))))
    print("range spanned: " + ", ".join(f"{v} {100 * s:.0f} %" for v, s in spans.items()))
    for c in choices:
        print(f"{c.code}: {c.reason}")
    return 0


def run_synth(args: argparse.Namespace) -> int:
    import csv

    from phenomvs.growth import synth_climate as sc

    layout = sc.greenhouse_layout(args.rows, args.columns)
    records = sc.sensor_readings(layout, days=args.days, seed=args.seed)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "layout.json").write_text(json.dumps(layout.as_dict(), indent=1, ensure_ascii=False) + "\n")
    with open(args.out_dir / "readings.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)
    print(args.out_dir / "layout.json")
    print(args.out_dir / "readings.csv")
    return 0


def _num(value) -> str:
    if value is None or value != value:
        return "—"
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.4g}"
