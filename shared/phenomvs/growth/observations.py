"""Observations: trait values of plants at capture times, as the service stores them.

Record format (CSV columns or JSON keys): ``plant`` (or ``plant_code``; a ``row-column``
code or any plant name), ``captured_at`` (or a timezone-aware ``datetime`` in memory) (ISO 8601 time with an offset; also ``date`` or ``measured_at``;
a bare date ``2024-03-05`` is noon of that day), ``trait`` (a scalar key of TRAITS.md,
e.g. ``plant_height``, or ``fruit_count``/``fruit_weight``), ``value`` and ``unit``
(converted to the trait's SI unit: cm -> m, cm² -> m², g -> kg; empty means the SI unit
already). Records of list or per-organ traits (``internode_lengths``, ``leaves...``) are
skipped and counted (:attr:`Observations.skipped`), so the store's series export reads as
is. The same loader reads computed observations, manual measurements and yield
records (per plant ``fruit_count`` and ``fruit_weight``, ``captured_at`` the harvest date,
optional). Every bad record is reported, and then nothing is imported.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.tables import (
    UploadError,
    check_moment,
    check_seconds,
    is_blank,
    iso_time,
    load_records,
    parse_number,
    parse_time,
    resolve_timezone,
)
from phenomvs.growth.units import lookup
from phenomvs.traits.result import TRAIT_UNITS

#: Scalar traits an observation may carry, with their SI unit.
OBSERVABLE: dict[str, str] = {k: u for k, u in TRAIT_UNITS.items()
                              if k not in ("internode_lengths", "stem_diameters", "phyllotaxy_angles")}
OBSERVABLE.update({"fruit_volume": "m³", "fruit_area": "m²", "vertical_diameter": "m", "transverse_diameter": "m",
                   "fruit_shape_index": "1", "fruit_weight": "kg"})
TIME_KEYS = ("captured_at", "date", "measured_at", "harvested_at", "timestamp")
#: Traits of TRAITS.md that are lists or per organ: valid observations that growth curves do not use.
#: Their records (e.g. in the store's series export) are skipped and counted, not refused.
LIST_TRAITS = ("internode_lengths", "stem_diameters", "phyllotaxy_angles")


def _is_list_trait(trait: str) -> bool:
    return trait in LIST_TRAITS or trait.startswith(("leaves", "fruits"))
_DATE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
_SECONDS_PER_DAY = 86400.0


@dataclass(frozen=True, eq=False)
class Observations:
    """Trait values: ``plant`` (N,), ``time`` (N,) s since 1970 UTC (NaN: undated), ``trait`` (N,), ``value`` (N,) SI."""

    plant: np.ndarray
    time: np.ndarray
    trait: np.ndarray
    value: np.ndarray
    skipped: int = 0  #: records of list or per-organ traits left out

    def __len__(self) -> int:
        return len(self.value)

    def plants(self) -> list[str]:
        return sorted(set(self.plant.tolist()), key=_code_key)

    def traits(self) -> list[str]:
        return [t for t in OBSERVABLE if t in set(self.trait.tolist())]

    def series(self, plant: str, trait: str) -> tuple[np.ndarray, np.ndarray]:
        """``(times (K,) s UTC, values (K,))`` of one plant's trait, in time order."""
        mask = (self.plant == plant) & (self.trait == trait)
        order = np.argsort(self.time[mask], kind="stable")
        return self.time[mask][order], self.value[mask][order]

    def final(self, trait: str) -> dict[str, float]:
        """``{plant: value of trait at its latest time}`` (undated records: the last one given)."""
        out = {}
        for plant in self.plants():
            t, v = self.series(plant, trait)
            if len(v) == 0:
                continue
            out[plant] = float(v[-1]) if np.all(np.isnan(t)) else float(v[np.nanargmax(t)])
        return out

    def total(self, trait: str) -> dict[str, float]:
        """``{plant: sum of trait over its records}``: a yield over several harvests."""
        out = {}
        for plant in self.plants():
            _, v = self.series(plant, trait)
            if len(v):
                out[plant] = float(v.sum())
        return out

    def subset(self, plants=None, traits=None) -> Observations:
        mask = np.ones(len(self), dtype=bool)
        if plants is not None:
            mask &= np.isin(self.plant, list(plants))
        if traits is not None:
            mask &= np.isin(self.trait, list(traits))
        return Observations(self.plant[mask], self.time[mask], self.trait[mask], self.value[mask])

    def to_records(self) -> list[dict]:
        return [{"plant": p, "captured_at": None if np.isnan(t) else iso_time(t), "trait": k, "value": float(v),
                 "unit": OBSERVABLE[k]} for p, t, k, v in zip(self.plant, self.time, self.trait, self.value)]


def make_observations(records: list[dict]) -> Observations:
    """Observations from already-clean dicts (``plant``, ``time`` s UTC or ``captured_at``, ``trait``, ``value`` SI)."""
    return parse_observations(records, name="records")


def parse_observations(source, timezone: str | None = None, name: str | None = None,
                       need_time: bool = True) -> Observations:
    """Validate and normalise an upload of observations (a path, bytes/text or a list of dicts).

    ``need_time=False`` accepts undated records (yield totals). Duplicate records (the
    same plant, trait and time) are refused. Raises :class:`UploadError` listing every
    bad record.
    """
    records, source_name, row_unit = load_records(source, name)
    return _observations_of([(number, [record], []) for number, record in records], source_name, row_unit,
                            resolve_timezone(timezone), need_time)


def _observations_of(numbered: list[tuple[int, list, list[str]]], source_name: str, row_unit: str, tzinfo,
                     need_time: bool) -> Observations:
    """Observations of ``[(number, [observation record, ...], [reason, ...]), ...]``: a numbered upload
    record may stand for several observations (a wide yield row) and may already be known bad
    (its reasons); every bad record is reported once, with all its reasons, under its own number."""
    if not numbered:
        raise PhenoMVSError(f"{source_name} holds no records")
    rows, problems = [], []
    seen: dict[tuple, int] = {}
    skipped = 0
    for number, records, known in numbered:
        reasons = list(known)
        for record in records:
            if isinstance(record, dict) and _is_list_trait(str(record.get("trait", "")).strip()):
                skipped += 1
                continue
            try:
                row = _parse_record(record, tzinfo, need_time)
            except ValueError as exc:
                reasons.append(str(exc))
                continue
            key = (row[0], row[1], row[2])
            if key in seen and not np.isnan(row[1]):
                reasons.append(f"repeats {row[0]} {row[2]} at {iso_time(row[1])} ({row_unit} {seen[key]})")
                continue
            seen[key] = number
            if not reasons:
                rows.append(row)
        if reasons:
            problems.append({"row": number, "reason": "; ".join(reasons)})
    if problems:
        raise UploadError(source_name, problems, row_unit)
    if not rows:
        raise PhenoMVSError(f"{source_name} holds no scalar trait values ({skipped} records of list traits)")
    plant, time, trait, value = zip(*rows)
    return Observations(np.array(plant, dtype=object), np.array(time, dtype=np.float64),
                        np.array(trait, dtype=object), np.array(value, dtype=np.float64), skipped=skipped)


#: Columns of a wide yield record besides its values (``plant_code``: the store's export names it so).
YIELD_KEYS = ("plant", "plant_code") + TIME_KEYS
_YIELD_VALUE = re.compile(r"^\s*(fruit_count|fruit_weight)\s*(?:\[(.*)\])?\s*$")


def wide_yield_record(record) -> tuple[list, list[str]]:
    """One upload record of a yield table -> ``([observation record, ...], [reason, ...])``.

    A long record (with ``trait``), a non-object or a CSV line already known bad passes as it
    is, for :func:`parse_observations` to judge. A wide record ``plant, fruit_count,
    fruit_weight[g]`` (optional harvest time) gives one observation per non-empty value; a
    column that is none of these (a typo such as ``fruit_wieght[g]`` would silently lose the
    weights) and a record with no value at all (nothing to store: a harvest typed half-way)
    are reasons to refuse it.
    """
    if not isinstance(record, dict) or "trait" in record or "__error__" in record:
        return [record], []
    base = {k: v for k, v in record.items() if str(k).strip().lower() in YIELD_KEYS}
    out, reasons = [], []
    for key, raw in record.items():
        if str(key).strip().lower() in YIELD_KEYS:
            continue
        m = _YIELD_VALUE.match(str(key))
        if m is None:
            reasons.append(f"column {str(key)!r} is not a yield column (plant, harvested_at, fruit_count, "
                           "fruit_weight[g]; or the long form plant, trait, value, unit)")
        elif not is_blank(raw):
            out.append({**base, "trait": m.group(1), "value": raw,
                        "unit": m.group(2) or ("count" if m.group(1) == "fruit_count" else "")})
    if not out and not reasons:
        reasons.append("no fruit_count or fruit_weight value")
    return out, reasons


def parse_yield(source, timezone: str | None = None, name: str | None = None) -> Observations:
    """Yield records, long (observation) or wide (``plant, fruit_count, fruit_weight[g]``) form, dated or not.

    Every bad record is reported under its own line or place (unknown columns and records without
    any value included), and then nothing is imported.
    """
    records, source_name, row_unit = load_records(source, name)
    numbered = [(number, *wide_yield_record(record)) for number, record in records]
    return _observations_of(numbered, source_name, row_unit, resolve_timezone(timezone), need_time=False)


def observations_from_result(plant: str, captured_at: str, result: dict) -> list[dict]:
    """Observation records of the scalar traits of one TRAITS.md result object (nulls left out)."""
    out = []
    for key, unit in OBSERVABLE.items():
        value = result.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value):
            out.append({"plant": plant, "captured_at": captured_at, "trait": key, "value": float(value),
                        "unit": unit})
    return out


def days_since(times: np.ndarray, origin: float) -> np.ndarray:
    """Seconds since 1970 -> days since ``origin`` (s)."""
    return (np.asarray(times, dtype=np.float64) - origin) / _SECONDS_PER_DAY


def _parse_record(record, tzinfo, need_time: bool) -> tuple[str, float, str, float]:
    if not isinstance(record, dict):
        raise ValueError("a record must be an object of fields")
    if "__error__" in record:
        raise ValueError(record["__error__"])
    lower = {str(k).strip().lower(): v for k, v in record.items()}
    reasons = []
    if is_blank(lower.get("plant")) and not is_blank(lower.get("plant_code")):
        lower["plant"] = lower["plant_code"]  # the store's series export names it so
    plant = "" if is_blank(lower.get("plant")) else str(lower["plant"]).strip()
    if not plant:
        reasons.append("no plant")
    time = float("nan")
    if "time" in lower and isinstance(lower["time"], (int, float)) and not isinstance(lower["time"], bool):
        try:
            time = check_seconds(float(lower["time"]))
        except ValueError as exc:
            reasons.append(str(exc))
    else:
        time_key = next((k for k in TIME_KEYS if not is_blank(lower.get(k))), None)
        if time_key is None:
            if need_time:
                reasons.append("no captured_at time")
        elif isinstance(lower[time_key], datetime):
            if lower[time_key].tzinfo is None and tzinfo is None:
                reasons.append("captured_at has no time zone")
            else:
                moment = lower[time_key]
                try:
                    time = check_moment(moment if moment.tzinfo else moment.replace(tzinfo=tzinfo))
                except ValueError as exc:
                    reasons.append(str(exc))
        else:
            text = str(lower[time_key]).strip()
            try:
                if _DATE.match(text):  # a calendar day: its noon, where a time zone shifts it least
                    text += "T12:00:00"
                    time = parse_time(text, tzinfo or resolve_timezone("UTC"))
                else:
                    time = parse_time(text, tzinfo)
            except ValueError as exc:
                reasons.append(str(exc))
    trait = "" if is_blank(lower.get("trait")) else str(lower["trait"]).strip()
    value = None
    if trait not in OBSERVABLE:
        reasons.append(f"unknown trait {trait!r} (a scalar key of TRAITS.md such as plant_height)"
                       if trait else "no trait")
    try:
        value = parse_number(lower.get("value"), trait or "value")
    except ValueError as exc:
        reasons.append(str(exc))
    if trait in OBSERVABLE and value is not None:
        unit = "" if is_blank(lower.get("unit")) else str(lower["unit"]).strip()
        si = OBSERVABLE[trait]
        if unit and unit != si:
            try:
                u = lookup(unit)
                if u.canonical != si:
                    raise ValueError(f"{trait} is in {si}, not {unit!r}")
                value = u.convert(value)
            except ValueError as exc:
                reasons.append(str(exc))
        if si == "count" and value is not None and (value < 0 or value != int(value)):
            reasons.append(f"{trait} must be a whole number >= 0, got {value:g}")
        elif si not in ("1", "deg") and value is not None and value < 0:
            reasons.append(f"{trait} cannot be negative, got {value:g}")
    if reasons:
        raise ValueError("; ".join(reasons))
    return plant, time, trait, float(value)


def _code_key(code: str):
    try:
        row, column = (int(p) for p in str(code).split("-"))
        return (0, row, column, "")
    except ValueError:
        return (1, 0, 0, str(code))
