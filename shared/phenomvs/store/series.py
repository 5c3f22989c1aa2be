"""Trait time series: the observations of a project, per plant and trait, as JSON-ready dicts or CSV.

A row is one value: plant, trait, element (index in a list trait, 0 for a scalar), capture time,
value and unit, with the capture and job that produced it. A series groups the rows of one
(plant, trait, element) in time order.

:func:`series_json` is what the API serves. On PostgreSQL the database builds the JSON document
itself: a dashboard's query of one trait over a project of 1,000 plants × 20 dates is 20,000 values,
and turning them into Python rows, grouping and encoding them costs three times the query. SQLite
goes the Python way (:func:`observation_rows`, :func:`group_series`); both give the same document.
"""

from __future__ import annotations

import csv
import functools
import io
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import (
    ARRAY,
    ColumnElement,
    DateTime,
    Integer,
    Select,
    Text,
    any_,
    bindparam,
    cast,
    func,
    literal,
    select,
)
from sqlalchemy.dialects.postgresql import aggregate_order_by, array_agg
from sqlalchemy.orm import Session

from phenomvs.errors import PhenoMVSError
from phenomvs.store.models import Observation, Plant
from phenomvs.store.times import as_utc, iso_utc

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


def _check_range(query: SeriesQuery) -> None:
    if query.start and query.end and as_utc(query.start) > as_utc(query.end):
        raise PhenoMVSError("'from' is later than 'to'")


def _conditions(query: SeriesQuery) -> list[ColumnElement[bool]]:
    """The WHERE clauses of ``query`` on the observations table."""
    _check_range(query)
    o = Observation.__table__.c
    conditions = [o.project_id == query.project_id]
    if query.plant_ids is not None:
        conditions.append(o.plant_id.in_(query.plant_ids))
    if query.traits is not None:
        conditions.append(o.trait.in_(query.traits))
    if query.start is not None:
        conditions.append(o.captured_at >= as_utc(query.start))
    if query.end is not None:
        conditions.append(o.captured_at <= as_utc(query.end))
    return conditions


def _too_many(max_rows: int) -> PhenoMVSError:
    return PhenoMVSError(f"more than {max_rows} values match; narrow the query by trait, plant or time")


def observation_rows(session: Session, query: SeriesQuery, max_rows: int = MAX_ROWS) -> list[dict]:
    """The observations matching ``query``, ordered by plant, trait, element and time."""
    o = Observation.__table__.c
    # Plain columns, not ORM objects: a season of a project is 10^5 values, and objects cost 10× more.
    statement = (select(o.plant_id, Plant.code, o.trait, o.element, o.captured_at, o.value, o.unit, o.capture_id,
                        o.job_id).join(Plant, Plant.id == o.plant_id).where(*_conditions(query))
                 .order_by(o.plant_id, o.trait, o.element, o.captured_at, o.id).limit(max_rows + 1))
    rows = [dict(zip(CSV_COLUMNS, row)) for row in session.execute(statement)]
    for row in rows:
        row["captured_at"] = as_utc(row["captured_at"])
    if len(rows) > max_rows:
        raise _too_many(max_rows)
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
    """The rows as CSV text (header first), in chunks; times as in the JSON (:func:`iso_utc`), values with full
    precision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for n, row in enumerate(rows, 1):
        writer.writerow([iso_utc(row["captured_at"]) if c == "captured_at" else
                         ("" if row[c] is None else repr(row[c]) if c == "value" else row[c]) for c in CSV_COLUMNS])
        if n % 2000 == 0:
            yield buffer.getvalue()
            buffer.seek(0)
            buffer.truncate()
    yield buffer.getvalue()


def series_json(session: Session, query: SeriesQuery, max_rows: int = MAX_ROWS) -> bytes:
    """The series matching ``query`` as one JSON document: ``{"project_id": …, "series": [{plant_id,
    plant_code, trait, element, unit, points: [{captured_at, value, capture_id, job_id}, …]}, …]}``.

    Series in the order of :func:`observation_rows`, points in time order; the same document on every
    database (built by PostgreSQL where it runs). More than ``max_rows`` values raise PhenoMVSError.
    """
    if session.get_bind().dialect.name == "postgresql":
        series = _postgres_series(session, query, max_rows)
    else:
        grouped = group_series(observation_rows(session, query, max_rows))
        for item in grouped:
            for point in item["points"]:
                point["captured_at"] = iso_utc(point["captured_at"])
        series = [json.dumps(item, separators=(",", ":")) for item in grouped]
    return series_document(query.project_id, series)


def _postgres_series(session: Session, query: SeriesQuery, max_rows: int) -> list[str]:
    """Each series as a JSON text, built by PostgreSQL (see the module's docstring and :func:`postgres_series_statement`)."""
    rows = session.execute(postgres_series_statement(*series_shape(query)), series_parameters(query)).all()
    return series_texts(rows, max_rows)


def series_texts(rows: Iterable[tuple[str, int]], max_rows: int = MAX_ROWS) -> list[str]:
    """The JSON texts of the rows of :func:`postgres_series_statement`; PhenoMVSError past ``max_rows`` values."""
    rows = list(rows)
    # Counted in the same pass, not before it: a second scan would cost more than the rare refusal.
    if sum(count for _, count in rows) > max_rows:
        raise _too_many(max_rows)
    return [text for text, _ in rows]


def series_shape(query: SeriesQuery) -> tuple[bool, bool, bool, bool]:
    """Which filters ``query`` has (plants, traits, start, end): the statement's shape."""
    return query.plant_ids is not None, query.traits is not None, query.start is not None, query.end is not None


def series_parameters(query: SeriesQuery) -> dict:
    """The named parameters of :func:`postgres_series_statement` for ``query``."""
    _check_range(query)
    return {"project_id": query.project_id, "plant_ids": list(query.plant_ids or ()),
            "traits": list(query.traits or ()), "start": query.start and as_utc(query.start),
            "end": query.end and as_utc(query.end)}


@functools.lru_cache(maxsize=16)
def postgres_series_statement(plants: bool, traits: bool, start: bool, end: bool) -> Select:
    """The series statement of one shape (:func:`series_shape`), its values in named parameters
    (:func:`series_parameters`): one statement, and one plan, for every query of that shape.

    The texts are put together with ``format`` rather than ``json_build_object``: the JSON functions cost
    twice as much per point, and only the strings (plant code, trait, unit) need JSON's escaping. Numbers
    are PostgreSQL's own output (shortest exact digits, as Python's ``repr``); times are ``to_json`` of the
    UTC time (ISO 8601, fraction only when there is one, trailing zeros dropped, as :func:`iso_utc`).
    """
    o = Observation.__table__.c
    conditions = [o.project_id == bindparam("project_id", type_=Integer)]
    if plants:
        conditions.append(o.plant_id == any_(bindparam("plant_ids", type_=ARRAY(Integer))))
    if traits:
        conditions.append(o.trait == any_(bindparam("traits", type_=ARRAY(Text))))
    if start:
        conditions.append(o.captured_at >= bindparam("start", type_=DateTime(timezone=True)))
    if end:
        conditions.append(o.captured_at <= bindparam("end", type_=DateTime(timezone=True)))
    in_time = (o.captured_at, o.id)
    as_json = func.to_json  # a string's JSON text, quotes and escapes included
    utc = func.to_json(func.timezone("UTC", o.captured_at)).op("#>>", return_type=Text)(literal([], ARRAY(Text)))
    point = func.format('{"captured_at":"%sZ","value":%s,"capture_id":%s,"job_id":%s}', utc, o.value, o.capture_id,
                        func.coalesce(cast(o.job_id, Text), "null"))
    unit = array_agg(aggregate_order_by(o.unit, *in_time))[1]  # the first point's, as group_series
    document = func.format('{"plant_id":%s,"plant_code":%s,"trait":%s,"element":%s,"unit":%s,"points":[%s]}',
                           o.plant_id, as_json(Plant.code), as_json(o.trait), o.element, as_json(unit),
                           func.string_agg(point, aggregate_order_by(literal(","), *in_time)))
    return (select(document, func.count()).select_from(Observation.__table__)
            .join(Plant, Plant.id == o.plant_id).where(*conditions)
            .group_by(o.plant_id, Plant.code, o.trait, o.element)
            .order_by(o.plant_id, o.trait, o.element))


def series_document(project_id: int, series: list[str]) -> bytes:
    """The JSON document of :func:`series_json` from its series' texts."""
    return f'{{"project_id":{int(project_id)},"series":[{",".join(series)}]}}'.encode()
