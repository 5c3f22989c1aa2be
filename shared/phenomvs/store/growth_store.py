"""Queries of the growth-and-climate tables: store an import, read it back as the growth core's inputs.

The core (:mod:`phenomvs.growth`) works on :class:`~phenomvs.growth.Readings` and
:class:`~phenomvs.growth.Observations`; this module turns rows into those (times as seconds since
1970 UTC, plants by code) and validated uploads into rows. Nothing here knows HTTP.
"""

from __future__ import annotations

from collections.abc import Iterable
from datetime import datetime, timezone

import numpy as np
from sqlalchemy import Select, insert, select
from sqlalchemy.orm import Session

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.layout import Layout
from phenomvs.growth.observations import OBSERVABLE, Observations
from phenomvs.growth.readings import Readings
from phenomvs.growth.tables import UploadError, load_records
from phenomvs.store.growth_models import EnvironmentReading, GrowthUpload, ManualMeasurement, YieldRecord
from phenomvs.store.models import Observation, Plant, Project
from phenomvs.store.times import as_utc

#: More readings than this in one map or comparison: narrow the time window.
MAX_READINGS = 2_000_000


def to_datetime(seconds: float) -> datetime:
    """Seconds since 1970 UTC -> an aware UTC datetime."""
    return datetime.fromtimestamp(float(seconds), tz=timezone.utc)


def to_seconds(moment: datetime | None) -> float:
    """An (aware or naive-UTC) datetime -> seconds since 1970 UTC; None -> NaN."""
    return float("nan") if moment is None else as_utc(moment).timestamp()


def project_layout(project: Project) -> Layout | None:
    """The project's greenhouse layout, or None when it has none."""
    return Layout.from_dict(project.layout) if project.layout else None


def require_layout(project: Project) -> Layout:
    layout = project_layout(project)
    if layout is None:
        raise PhenoMVSError(f"project {project.id} has no greenhouse layout: PUT one to "
                            f"/api/v1/projects/{project.id}/layout first")
    return layout


def row_column(layout: Layout, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fractional layout (row, column) (N,) of floor-plan points ``x``, ``y`` (N,) metres: the inverse of
    :meth:`~phenomvs.growth.layout.Layout.position_rc`."""
    u, v = layout.axes
    d = np.column_stack([x, y]) - np.asarray(layout.origin, dtype=np.float64)
    return d @ v / layout.row_spacing + 1.0, d @ u / layout.plant_spacing + 1.0


# ----------------------------------------------------------------------------- uploads


def new_upload(db: Session, project_id: int, kind: str, name: str, records: int, rows: int,
               summary: dict | None, user_id: int | None) -> GrowthUpload:
    upload = GrowthUpload(project_id=project_id, kind=kind, name=name[:255], records=records, rows=rows,
                          summary=summary, created_by=user_id)
    db.add(upload)
    db.flush()
    return upload


def stored_units(db: Session, project_id: int) -> dict[str, str]:
    """``{variable: unit}`` of the readings already stored in the project."""
    rows = db.execute(select(EnvironmentReading.variable, EnvironmentReading.unit)
                      .where(EnvironmentReading.project_id == project_id).distinct())
    return {variable: unit for variable, unit in rows}


def store_readings(db: Session, project_id: int, readings: Readings, layout: Layout | None, name: str,
                   records: int, user_id: int | None) -> GrowthUpload:
    """Add validated ``readings`` as one upload (not committed); a variable must keep its unit across uploads."""
    existing = stored_units(db, project_id)
    clashes = [f"{v} is stored in {existing[v]}, this upload gives it in {u}" for v, u in readings.units.items()
               if v in existing and existing[v] != u]
    if clashes:
        raise PhenoMVSError("; ".join(clashes) + ": one unit per variable in a project (rename the variable, "
                            "e.g. par for light in µmol m⁻² s⁻¹)")
    upload = new_upload(db, project_id, "readings", name, records, len(readings), readings.summary(), user_id)
    rows, columns, by_layout = placement(readings, layout)
    # A Core insert of plain dicts: an import of a season holds 10⁵–10⁶ readings, too many for ORM objects.
    db.execute(insert(EnvironmentReading), [
        {"project_id": project_id, "upload_id": upload.id, "sensor": str(s)[:120], "x": float(x), "y": float(y),
         "row": None if r is None else float(r), "column": None if c is None else float(c), "by_layout": bool(b),
         "measured_at": to_datetime(t), "variable": str(n), "value": float(v), "unit": readings.units[n]}
        for t, s, x, y, r, c, b, n, v in zip(readings.time, readings.sensor, readings.x, readings.y, rows, columns,
                                             by_layout, readings.variable, readings.value)])
    db.flush()
    return upload


def placement(readings: Readings, layout: Layout | None) -> tuple[list, list, np.ndarray]:
    """``(rows, columns, by_layout)`` (N,) to store: the upload's own row/column where it located a reading
    so (``by_layout`` True), else the place of its x/y in ``layout`` (None without one)."""
    by_layout = readings.by_layout()
    if layout is None:
        rows = columns = np.full(len(readings), np.nan)
    else:
        rows, columns = row_column(layout, readings.x, readings.y)
    if by_layout.any():
        rows, columns = np.where(by_layout, readings.row, rows), np.where(by_layout, readings.column, columns)
    return ([None if np.isnan(r) else float(r) for r in rows], [None if np.isnan(c) else float(c) for c in columns],
            by_layout)


def readings_statement(project_id: int, variables: Iterable[str] | None = None, start: datetime | None = None,
                       end: datetime | None = None, sensor: str | None = None,
                       upload_id: int | None = None) -> Select:
    """The readings of the project in a window (both ends inclusive, UTC), optionally of some variables."""
    if start is not None and end is not None and as_utc(start) > as_utc(end):
        raise PhenoMVSError("'from' is later than 'to'")
    statement = select(EnvironmentReading).where(EnvironmentReading.project_id == project_id)
    if variables is not None:
        statement = statement.where(EnvironmentReading.variable.in_(list(variables)))
    if start is not None:
        statement = statement.where(EnvironmentReading.measured_at >= as_utc(start))
    if end is not None:
        statement = statement.where(EnvironmentReading.measured_at <= as_utc(end))
    if sensor is not None:
        statement = statement.where(EnvironmentReading.sensor == sensor)
    if upload_id is not None:
        statement = statement.where(EnvironmentReading.upload_id == upload_id)
    return statement


def load_readings(db: Session, project_id: int, variables: Iterable[str] | None = None,
                  start: datetime | None = None, end: datetime | None = None,
                  layout: Layout | None = None) -> Readings:
    """The project's readings (in the window) as the core's :class:`~phenomvs.growth.Readings`.

    With ``layout`` (the project's current one), readings uploaded by row/column have their x/y
    recomputed from it (:meth:`~phenomvs.growth.Readings.placed`): a layout changed since the
    upload moves them with the plants; readings given in metres stay where they were given.
    """
    columns = (EnvironmentReading.measured_at, EnvironmentReading.x, EnvironmentReading.y,
               EnvironmentReading.variable, EnvironmentReading.value, EnvironmentReading.sensor,
               EnvironmentReading.unit, EnvironmentReading.row, EnvironmentReading.column,
               EnvironmentReading.by_layout)
    statement = readings_statement(project_id, variables, start, end).with_only_columns(*columns)
    rows = db.execute(statement.order_by(EnvironmentReading.id).limit(MAX_READINGS + 1)).all()
    if len(rows) > MAX_READINGS:
        raise PhenoMVSError(f"more than {MAX_READINGS} readings in the window; narrow it with from and to")
    if not rows:
        which = ", ".join(variables) if variables is not None else "any variable"
        raise PhenoMVSError(f"no readings of {which} in project {project_id} in the window: upload some to "
                            f"/api/v1/projects/{project_id}/environment/readings")
    units = {}
    for row in rows:
        units.setdefault(row[3], row[6])
    nan = float("nan")
    readings = Readings(time=np.array([to_seconds(r[0]) for r in rows], dtype=np.float64),
                        x=np.array([r[1] for r in rows], dtype=np.float64),
                        y=np.array([r[2] for r in rows], dtype=np.float64),
                        variable=np.array([r[3] for r in rows], dtype=object),
                        value=np.array([r[4] for r in rows], dtype=np.float64),
                        sensor=np.array([r[5] for r in rows], dtype=object), units=units,
                        row=np.array([r[7] if r[9] and r[7] is not None else nan for r in rows], dtype=np.float64),
                        column=np.array([r[8] if r[9] and r[8] is not None else nan for r in rows],
                                        dtype=np.float64))
    return readings if layout is None else readings.placed(layout)


def current_xy(reading: EnvironmentReading, layout: Layout | None) -> tuple[float, float]:
    """``(x, y)`` metres of a stored reading in the current ``layout`` (see :func:`load_readings`)."""
    if layout is None or not reading.by_layout or reading.row is None or reading.column is None:
        return reading.x, reading.y
    p = layout.position_rc(reading.row, reading.column)
    return float(p[0]), float(p[1])


# ----------------------------------------------------------------------------- plants by code


def plant_ids_by_code(db: Session, project_id: int) -> dict[str, int]:
    return dict(db.execute(select(Plant.code, Plant.id).where(Plant.project_id == project_id)).all())


def unknown_plants(source, codes: Iterable[str], name: str | None = None) -> list[dict]:
    """``[{row, reason}]`` of the records of ``source`` whose ``plant`` is not one of ``codes``."""
    known = set(codes)
    records, _, _ = load_records(source, name)
    problems = []
    for number, record in records:
        if not isinstance(record, dict):
            continue
        lower = {str(k).strip().lower(): v for k, v in record.items()}
        plant = lower.get("plant") if lower.get("plant") not in (None, "") else lower.get("plant_code")
        if plant is not None and str(plant).strip() and str(plant).strip() not in known:
            problems.append({"row": number, "reason": f"plant {str(plant).strip()!r} is not in the project: add it "
                                                      f"first (POST …/plants)"})
    return problems


def merge_problems(*lists: list[dict]) -> list[dict]:
    """One entry per row (reasons joined), in row order."""
    by_row: dict = {}
    for problems in lists:
        for p in problems:
            by_row.setdefault(p["row"], []).append(p["reason"])
    return [{"row": row, "reason": "; ".join(reasons)} for row, reasons in sorted(by_row.items(),
                                                                                   key=lambda kv: kv[0] or 0)]


def check_plants(parse, source, codes: Iterable[str], name: str):
    """Run ``parse(source)`` and check every record's plant against ``codes``: one :class:`UploadError`
    listing every bad record (format and unknown plant) or the parsed value."""
    parsed, problems, unit = None, [], "line"
    try:
        parsed = parse(source)
    except UploadError as exc:
        problems, unit = exc.problems, exc.unit
    missing = unknown_plants(source, codes, name)
    if problems or missing:
        if not problems:
            _, _, unit = load_records(source, name)
        raise UploadError(name, merge_problems(problems, missing), unit)
    return parsed


# ----------------------------------------------------------------------------- yields and manual values


def store_yields(db: Session, project_id: int, yields: Observations, name: str, records: int,
                 user_id: int | None) -> GrowthUpload:
    """Add yield observations (``fruit_count``/``fruit_weight`` per plant, dated or not) as one upload.

    A wide record (count and weight of one harvest) becomes one row: values of the same plant and
    time pair up in upload order; a value with no partner is a row of its own.
    """
    ids = plant_ids_by_code(db, project_id)
    merged: list[dict] = []
    for plant, t, trait, value in zip(yields.plant, yields.time, yields.trait, yields.value):
        key = (plant, None if np.isnan(t) else float(t))
        slot = "fruit_count" if trait == "fruit_count" else "fruit_weight"
        row = next((r for r in merged if r["key"] == key and r[slot] is None), None)
        if row is None:
            row = {"key": key, "fruit_count": None, "fruit_weight": None}
            merged.append(row)
        row[slot] = int(round(value)) if slot == "fruit_count" else float(value)
    upload = new_upload(db, project_id, "yields", name, records, len(merged),
                        {"plants": len({r["key"][0] for r in merged})}, user_id)
    db.add_all(YieldRecord(project_id=project_id, upload_id=upload.id, plant_id=ids[r["key"][0]],
                           harvested_at=None if r["key"][1] is None else to_datetime(r["key"][1]),
                           fruit_count=r["fruit_count"], fruit_weight=r["fruit_weight"]) for r in merged)
    db.flush()
    return upload


def project_yields(db: Session, project_id: int) -> Observations | None:
    """The project's yield records as observations of ``fruit_count`` and ``fruit_weight`` (None if none)."""
    rows = db.execute(select(Plant.code, YieldRecord.harvested_at, YieldRecord.fruit_count, YieldRecord.fruit_weight)
                      .join(Plant, Plant.id == YieldRecord.plant_id)
                      .where(YieldRecord.project_id == project_id).order_by(YieldRecord.id)).all()
    plant, time, trait, value = [], [], [], []
    for code, when, count, weight in rows:
        for key, v in (("fruit_count", count), ("fruit_weight", weight)):
            if v is not None:
                plant.append(code)
                time.append(to_seconds(when))
                trait.append(key)
                value.append(float(v))
    if not value:
        return None
    return Observations(np.array(plant, dtype=object), np.array(time, dtype=np.float64),
                        np.array(trait, dtype=object), np.array(value, dtype=np.float64))


def store_manual(db: Session, project_id: int, manual: Observations, name: str, records: int,
                 user_id: int | None) -> GrowthUpload:
    """Add manual measurements (SI values, dated) as one upload (not committed)."""
    ids = plant_ids_by_code(db, project_id)
    upload = new_upload(db, project_id, "manual", name, records, len(manual),
                        {"traits": manual.traits(), "plants": len(manual.plants())}, user_id)
    db.add_all(ManualMeasurement(project_id=project_id, upload_id=upload.id, plant_id=ids[p],
                                 measured_at=to_datetime(t), trait=str(k), value=float(v), unit=OBSERVABLE[k])
               for p, t, k, v in zip(manual.plant, manual.time, manual.trait, manual.value))
    db.flush()
    return upload


def manual_observations(db: Session, project_id: int, traits: Iterable[str] | None = None) -> Observations | None:
    """The project's manual measurements as :class:`~phenomvs.growth.Observations` (None if none)."""
    statement = (select(Plant.code, ManualMeasurement.measured_at, ManualMeasurement.trait, ManualMeasurement.value)
                 .join(Plant, Plant.id == ManualMeasurement.plant_id)
                 .where(ManualMeasurement.project_id == project_id))
    if traits is not None:
        statement = statement.where(ManualMeasurement.trait.in_(list(traits)))
    return _observations(db.execute(statement.order_by(ManualMeasurement.id)).all())


def project_observations(db: Session, project_id: int, traits: Iterable[str] | None = None,
                         plant_ids: Iterable[int] | None = None) -> Observations | None:
    """The computed scalar observations (TRAITS.md keys, ``element`` 0) of the project, by plant code."""
    statement = (select(Plant.code, Observation.captured_at, Observation.trait, Observation.value)
                 .join(Plant, Plant.id == Observation.plant_id)
                 .where(Observation.project_id == project_id, Observation.element == 0,
                        Observation.trait.in_(list(traits) if traits is not None else list(OBSERVABLE))))
    if plant_ids is not None:
        statement = statement.where(Observation.plant_id.in_(list(plant_ids)))
    return _observations(db.execute(statement.order_by(Observation.plant_id, Observation.captured_at,
                                                       Observation.id)).all())


def _observations(rows) -> Observations | None:
    rows = [r for r in rows if r[2] in OBSERVABLE]
    if not rows:
        return None
    return Observations(np.array([r[0] for r in rows], dtype=object),
                        np.array([to_seconds(r[1]) for r in rows], dtype=np.float64),
                        np.array([r[2] for r in rows], dtype=object),
                        np.array([float(r[3]) for r in rows], dtype=np.float64))
