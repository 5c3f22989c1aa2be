"""Trait time series: the observations of a project, per plant and trait, as JSON-ready dicts or CSV.

A row is one value: plant, trait, element (index in a list trait, 0 for a scalar), capture time,
value and unit, with the capture and job that produced it. A series groups the rows of one
(plant, trait, element) in time order.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from phenomvs.errors import PhenoMVSError
from phenomvs.store.models import Observation, Plant
from phenomvs.store.times import as_utc

CSV_COLUMNS = ("plant_id", "plant_code", "trait", "element", "captured_at", "value", "unit", "capture_id", "job_id")
#: More rows than this in one answer: the caller must narrow the query (by trait, plant or time).
MAX_ROWS = 500_000


@dataclass(frozen=True)
class SeriesQuery:
    project_id: int
    plant_ids: tuple[int, ...] | None = None
    traits: tuple[str, ...] | None = None
    start: datetime | None = None  # inclusive
    end: datetime | None = None  # inclusive


def observation_rows(session: Session, query: SeriesQuery, max_rows: int = MAX_ROWS) -> list[dict]:
    """The observations matching ``query``, ordered by plant, trait, element and time."""
    if query.start and query.end and as_utc(query.start) > as_utc(query.end):
        raise PhenoMVSError("'from' is later than 'to'")
    o = Observation.__table__.c
    # Plain columns, not ORM objects: a season of a project is 10^5 values, and objects cost 10× more.
    statement = (select(o.plant_id, Plant.code, o.trait, o.element, o.captured_at, o.value, o.unit, o.capture_id,
                        o.job_id).join(Plant, Plant.id == o.plant_id).where(o.project_id == query.project_id))
    if query.plant_ids is not None:
        statement = statement.where(o.plant_id.in_(query.plant_ids))
    if query.traits is not None:
        statement = statement.where(o.trait.in_(query.traits))
    if query.start is not None:
        statement = statement.where(o.captured_at >= as_utc(query.start))
    if query.end is not None:
        statement = statement.where(o.captured_at <= as_utc(query.end))
    statement = statement.order_by(o.plant_id, o.trait, o.element, o.captured_at, o.id).limit(max_rows + 1)
    rows = [dict(zip(CSV_COLUMNS, row)) for row in session.execute(statement)]
    for row in rows:
        row["captured_at"] = as_utc(row["captured_at"])
    if len(rows) > max_rows:
        raise PhenoMVSError(f"more than {max_rows} values match; narrow the query by trait, plant or time")
    return rows


def group_series(rows: Iterable[dict]) -> list[dict]:
    """Rows (in the order of :func:`observation_rows`) grouped per (plant, trait, element)."""
    series: list[dict] = []
    for row in rows:
        key = (row["plant_id"], row["trait"], row["element"])
        if not series or series[-1]["_key"] != key:
            series.append({"_key": key, "plant_id": row["plant_id"], "plant_code": row["plant_code"],
                           "trait": row["trait"], "element": row["element"], "unit": row["unit"], "points": []})
        series[-1]["points"].append({"captured_at": row["captured_at"], "value": row["value"],
                                     "capture_id": row["capture_id"], "job_id": row["job_id"]})
    for item in series:
        del item["_key"]
    return series


def csv_lines(rows: Iterable[dict]) -> Iterator[str]:
    """The rows as CSV text (header first), in chunks; times in ISO 8601 UTC, values with full precision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for n, row in enumerate(rows, 1):
        writer.writerow([row["captured_at"].isoformat() if c == "captured_at" else
                         ("" if row[c] is None else repr(row[c]) if c == "value" else row[c]) for c in CSV_COLUMNS])
        if n % 2000 == 0:
            yield buffer.getvalue()
            buffer.seek(0)
            buffer.truncate()
    yield buffer.getvalue()
