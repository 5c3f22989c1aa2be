"""Environment sensor readings: parse and validate an upload, normalise units, select a window.

Record format (CSV columns or JSON keys; names are case-insensitive):

- time: ``timestamp`` (or ``time``, ``datetime``), ISO 8601 with an offset
  (``2024-03-05T14:00:00+01:00``, ``...Z``); a time without one is read in the
  upload's time zone when one is given, and refused otherwise;
- location, one of: ``row`` and ``column`` (a plant position of the layout, may be
  fractional for a sensor between plants), ``x`` and ``y`` (metres on the floor plan),
  or ``plant`` (a ``row-column`` code);
- optional ``sensor``: a name (default: the location);
- the values, in either form:

  - *wide*: one column per variable, named with its unit in brackets:
    ``temperature[°C]``, ``humidity[%]``, ``light[klx]``, ``co2[ppm]``; an empty cell
    is no reading;
  - *long*: columns ``variable``, ``value``, ``unit``.

Units are converted to the canonical one of their quantity (:mod:`phenomvs.growth.units`:
°F -> °C, klx -> lx ...); a unit outside that table is kept as given for any other variable
(``soil_moisture[m³/m³]``), refused for a well-known one, and a unit of the wrong quantity
for a well-known variable (humidity in °C) and implausible values are refused. Every bad record is
reported with its line (CSV) or place (JSON) and reason, and then nothing is imported
(:class:`phenomvs.growth.tables.UploadError`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.layout import Layout, parse_code
from phenomvs.growth.tables import (
    UploadError,
    is_blank,
    iso_time,
    load_records,
    parse_number,
    parse_time,
    resolve_timezone,
)
from phenomvs.growth.units import normalise

TIME_KEYS = ("timestamp", "time", "datetime")
LOCATION_KEYS = ("row", "column", "x", "y", "plant", "sensor")
_WIDE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_ ]*?)\s*[\[(]\s*(.+?)\s*[\])]\s*$")
_NAME = re.compile(r"^[a-z_][a-z0-9_]*$")


@dataclass(frozen=True, eq=False)
class Readings:
    """Validated readings, one row per (time, place, variable), values in canonical units.

    ``time`` (N,) seconds since 1970 UTC; ``x``, ``y`` (N,) metres on the floor plan;
    ``variable`` (N,) names; ``value`` (N,) floats; ``sensor`` (N,) names;
    ``units`` maps each variable to its canonical unit. ``row``, ``column`` (N,) are the
    layout place of readings located by row/column or plant (NaN for those located by
    ``x``/``y``), so their ``x``/``y`` can follow a later change of the layout
    (:meth:`placed`); None when no reading was located so.
    """

    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    variable: np.ndarray
    value: np.ndarray
    sensor: np.ndarray
    units: dict[str, str]
    row: np.ndarray | None = None
    column: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.value)

    def by_layout(self) -> np.ndarray:
        """Boolean mask (N,) of the readings located by layout row/column (or plant code)."""
        if self.row is None or self.column is None:
            return np.zeros(len(self), dtype=bool)
        return np.isfinite(self.row) & np.isfinite(self.column)

    def placed(self, layout: Layout) -> Readings:
        """These readings with the ``x``/``y`` of those located by row/column recomputed from ``layout``.

        A sensor given as "row 2, column 3.5" stands between those plants whatever the spacing: when
        the layout changes after the upload, the metres stored then are stale, its row and column are not.
        """
        mask = self.by_layout()
        if not mask.any():
            return self
        u, v = layout.axes
        origin = np.asarray(layout.origin, dtype=np.float64)
        x, y = self.x.copy(), self.y.copy()
        dc = (self.column[mask] - 1.0) * layout.plant_spacing
        dr = (self.row[mask] - 1.0) * layout.row_spacing
        x[mask] = origin[0] + dc * u[0] + dr * v[0]
        y[mask] = origin[1] + dc * u[1] + dr * v[1]
        return replace(self, x=x, y=y)

    def variables(self) -> list[str]:
        return sorted(self.units)

    def select(self, variable: str, start: float | None = None, end: float | None = None) -> np.ndarray:
        """Boolean mask (N,) of ``variable``'s readings with ``start <= time <= end`` (seconds, UTC)."""
        if variable not in self.units:
            raise PhenoMVSError(f"no readings of {variable!r}; the upload has {', '.join(self.variables()) or 'none'}")
        mask = self.variable == variable
        if start is not None:
            mask &= self.time >= start
        if end is not None:
            mask &= self.time <= end
        return mask

    def sensor_values(self, variable: str, start: float | None = None, end: float | None = None,
                      statistic: str = "mean") -> SensorValues:
        """One value per sensor place over the window: the ``mean``, ``median``, ``min`` or ``max``."""
        reduce = {"mean": np.mean, "median": np.median, "min": np.min, "max": np.max}.get(statistic)
        if reduce is None:
            raise PhenoMVSError(f"statistic must be mean, median, min or max, got {statistic!r}")
        mask = self.select(variable, start, end)
        if not mask.any():
            raise PhenoMVSError(f"no readings of {variable} in the window {_window_text(start, end)}")
        keys = [(s, round(float(x), 6), round(float(y), 6))
                for s, x, y in zip(self.sensor[mask], self.x[mask], self.y[mask])]
        groups: dict[tuple, list[float]] = {}
        for key, v in zip(keys, self.value[mask]):
            groups.setdefault(key, []).append(float(v))
        ordered = sorted(groups)
        return SensorValues(
            names=[k[0] for k in ordered],
            xy=np.array([[k[1], k[2]] for k in ordered], dtype=np.float64),
            values=np.array([reduce(groups[k]) for k in ordered], dtype=np.float64),
            counts=np.array([len(groups[k]) for k in ordered], dtype=np.int64),
            variable=variable, unit=self.units[variable], statistic=statistic,
            start=float(self.time[mask].min()), end=float(self.time[mask].max()),
        )

    def summary(self) -> dict:
        """JSON-able overview: counts, variables with units and ranges, time span, sensors."""
        out = {"readings": len(self), "sensors": len(set(self.sensor.tolist())), "variables": {}}
        if len(self):
            out["start"], out["end"] = iso_time(self.time.min()), iso_time(self.time.max())
        for name in self.variables():
            v = self.value[self.variable == name]
            out["variables"][name] = {"unit": self.units[name], "n": int(len(v)),
                                      "min": float(v.min()), "max": float(v.max()), "mean": float(v.mean())}
        return out

    def to_records(self) -> list[dict]:
        """Long-form records (x/y location, UTC time) that :func:`parse_readings` reads back unchanged."""
        return [{"timestamp": iso_time(t), "sensor": s, "x": float(x), "y": float(y), "variable": n,
                 "value": float(v), "unit": self.units[n]}
                for t, s, x, y, n, v in zip(self.time, self.sensor, self.x, self.y, self.variable, self.value)]


@dataclass(frozen=True, eq=False)
class SensorValues:
    """One value of a variable per sensor place over a time window.

    ``xy`` (S, 2) metres, ``values`` (S,) in ``unit``, ``counts`` (S,) readings each;
    ``start``/``end`` the times (s, UTC) of the first and last reading used.
    """

    names: list[str]
    xy: np.ndarray
    values: np.ndarray
    counts: np.ndarray
    variable: str
    unit: str
    statistic: str
    start: float
    end: float

    def as_dict(self) -> dict:
        return {"variable": self.variable, "unit": self.unit, "statistic": self.statistic,
                "start": iso_time(self.start), "end": iso_time(self.end),
                "sensors": [{"name": n, "x": float(p[0]), "y": float(p[1]), "value": float(v), "readings": int(c)}
                            for n, p, v, c in zip(self.names, self.xy, self.values, self.counts)]}


def parse_readings(source, layout: Layout | None = None, timezone: str | None = None,
                   name: str | None = None) -> Readings:
    """Validate and normalise an upload of readings (a path, bytes/text or a list of dicts).

    ``layout`` turns ``row``/``column`` and ``plant`` locations into metres (without
    one only ``x``/``y`` are accepted); ``timezone`` is the zone of times given
    without an offset. Raises :class:`UploadError` listing every bad record.
    """
    records, source_name, row_unit = load_records(source, name)
    tzinfo = resolve_timezone(timezone)
    problems: list[dict] = []
    rows: list[tuple] = []  # (number, time, x, y, sensor, variable, value, quantity, unit, row, column)
    if not records:
        raise PhenoMVSError(f"{source_name} holds no readings")
    for number, record in records:
        try:
            rows.extend((number, *r) for r in _parse_record(record, layout, tzinfo))
        except ValueError as exc:
            problems.append({"row": number, "reason": str(exc)})
    # One quantity per variable: the first one seen sets it, rows with another are bad.
    quantity_of: dict[str, tuple[str, str]] = {}
    for number, *_, variable, _value, quantity, unit, _row, _column in rows:
        first = quantity_of.setdefault(variable, (quantity, unit))
        if first[0] != quantity:
            problems.append({"row": number, "reason": f"{variable} in {unit} ({quantity}) but earlier records give "
                                                      f"it in {first[1]} ({first[0]}); one quantity per variable"})
    if problems:
        problems.sort(key=lambda p: p["row"])
        raise UploadError(source_name, problems, row_unit)
    if not rows:
        raise PhenoMVSError(f"{source_name} holds no readings (every value cell is empty)")
    columns = list(zip(*rows))
    units = {}
    for variable, unit in zip(columns[5], columns[8]):
        units.setdefault(variable, unit)
    return Readings(time=np.array(columns[1], dtype=np.float64), x=np.array(columns[2], dtype=np.float64),
                    y=np.array(columns[3], dtype=np.float64), sensor=np.array(columns[4], dtype=object),
                    variable=np.array(columns[5], dtype=object), value=np.array(columns[6], dtype=np.float64),
                    units=units, row=np.array(columns[9], dtype=np.float64),
                    column=np.array(columns[10], dtype=np.float64))


def _parse_record(record, layout: Layout | None, tzinfo) -> list[tuple]:
    """The readings of one record, or ``ValueError`` with every reason it is bad."""
    if not isinstance(record, dict):
        raise ValueError("a record must be an object of fields")
    if "__error__" in record:
        raise ValueError(record["__error__"])
    fields = {str(k).strip(): v for k, v in record.items()}
    lower = {k.lower(): v for k, v in fields.items()}
    reasons: list[str] = []
    time = None
    time_key = next((k for k in TIME_KEYS if k in lower), None)
    if time_key is None:
        reasons.append("no timestamp")
    else:
        try:
            time = parse_time(lower[time_key], tzinfo)
        except ValueError as exc:
            reasons.append(str(exc))
    xy = None
    try:
        xy = _location(lower, layout)
    except ValueError as exc:
        reasons.append(str(exc))
    values = []
    try:
        values = _values(fields, lower)
    except ValueError as exc:
        reasons.append(str(exc))
    if reasons:
        raise ValueError("; ".join(reasons))
    sensor = str(lower["sensor"]).strip() if not is_blank(lower.get("sensor")) else f"({xy[0]:.3f}, {xy[1]:.3f})"
    return [(time, xy[0], xy[1], sensor, variable, value, quantity, unit, xy[2], xy[3])
            for variable, value, quantity, unit in values]


def _location(lower: dict, layout: Layout | None) -> tuple[float, float, float, float]:
    """``(x, y, row, column)`` of a record: metres, and the layout place (NaN, NaN when given as x/y)."""
    has = {k: not is_blank(lower.get(k)) for k in ("row", "column", "x", "y", "plant")}
    given = [k for k in ("row", "column", "x", "y", "plant") if has[k]]
    if has["x"] or has["y"]:
        if not (has["x"] and has["y"]) or has["row"] or has["column"] or has["plant"]:
            raise ValueError(f"location needs x and y, or row and column, or plant; got {', '.join(given)}")
        return parse_number(lower["x"], "x"), parse_number(lower["y"], "y"), float("nan"), float("nan")
    if has["row"] or has["column"] or has["plant"]:
        if layout is None:
            raise ValueError("a row/column or plant location needs the greenhouse layout (or give x and y)")
        if has["plant"]:
            if has["row"] or has["column"]:
                raise ValueError("give plant, or row and column, not both")
            try:
                row, column = parse_code(lower["plant"])
            except Exception as exc:  # noqa: BLE001 - PhenoMVSError from parse_code, reported per row
                raise ValueError(str(exc)) from None
        elif has["row"] and has["column"]:
            row, column = parse_number(lower["row"], "row"), parse_number(lower["column"], "column")
        else:
            raise ValueError("location needs both row and column")
        if not (0.5 <= row <= layout.rows + 0.5 and 0.5 <= column <= layout.columns + 0.5):
            raise ValueError(f"row {row:g}, column {column:g} is outside the layout "
                             f"({layout.rows} rows x {layout.columns} columns)")
        p = layout.position_rc(row, column)
        return float(p[0]), float(p[1]), float(row), float(column)
    raise ValueError("no location (x and y, row and column, or plant)")


def _values(fields: dict, lower: dict) -> list[tuple[str, float, str, str]]:
    """``[(variable, canonical value, quantity, canonical unit), ...]`` of a long or wide record."""
    if "variable" in lower:
        variable = str(lower.get("variable") or "").strip().lower()
        if not _NAME.match(variable):
            raise ValueError(f"variable name must be a word such as light or co2, got {lower.get('variable')!r}")
        value = parse_number(lower.get("value"), variable)
        try:
            converted, unit = normalise(value, str(lower.get("unit") or ""), variable)
        except ValueError as exc:
            raise ValueError(f"{variable}: {exc}" if "unknown unit" in str(exc) else str(exc)) from None
        return [(variable, converted, unit.quantity, unit.canonical)]
    out, reasons = [], []
    known = set(TIME_KEYS) | set(LOCATION_KEYS) | {"unit", "value"}
    for key, raw in fields.items():
        if key.lower() in known:
            continue
        match = _WIDE.match(key)
        if match is None:
            reasons.append(f"column {key!r} needs its unit, e.g. {key}[°C]")
            continue
        variable = match.group(1).strip().lower().replace(" ", "_")
        if is_blank(raw):
            continue
        try:
            converted, unit = normalise(parse_number(raw, variable), match.group(2), variable)
            out.append((variable, converted, unit.quantity, unit.canonical))
        except ValueError as exc:
            reasons.append(str(exc))
    if reasons:
        raise ValueError("; ".join(reasons))
    if not out and not any(_WIDE.match(k) for k in fields):
        raise ValueError("no values: give variable, value and unit, or columns such as temperature[°C]")
    return out


def _window_text(start, end) -> str:
    return f"{iso_time(start) if start is not None else '...'} to {iso_time(end) if end is not None else '...'}"
