"""Trait time series as served: the JSON document of :func:`phenomvs.store.series.series_json`, on both
databases (PostgreSQL builds it in SQL, SQLite in Python), checked against the values seeded."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import pytest

from phenomvs.errors import PhenoMVSError
from phenomvs.store.db import transaction
from phenomvs.store.models import Capture, CaptureSource, Job, JobState, Observation, Plant, Project
from phenomvs.store.series import SeriesQuery, series_json

# Out of time order on purpose, one with microseconds. In UTC, as the store keeps them (the API's
# schemas convert what clients send; SQLite would keep another zone's wall time as it is).
MOMENTS = [datetime(2026, 5, 15, 9, tzinfo=timezone.utc),
           datetime(2026, 5, 1, 9, 30, tzinfo=timezone.utc),
           datetime(2026, 5, 8, 9, 0, 0, 250_000, tzinfo=timezone.utc)]
TEXTS = {0: "2026-05-15T09:00:00Z", 1: "2026-05-01T09:30:00Z", 2: "2026-05-08T09:00:00.25Z"}
IN_TIME = [1, 2, 0]  # MOMENTS' indices in time order


@pytest.fixture
def seeded(sessions):
    """Two plants (the second made first, so ids do not follow codes), three captures each, a scalar trait
    and a list trait; one plant's values carry their job, the other's none."""
    values = {}
    with transaction(sessions) as db:
        project, other = Project(name="season"), Project(name="other season")
        db.add_all([project, other])
        db.flush()
        plants = [Plant(project_id=project.id, code="10-54"), Plant(project_id=project.id, code='row "A"/1')]
        stranger = Plant(project_id=other.id, code="10-54")
        db.add_all([*plants, stranger])
        db.flush()
        for p, plant in enumerate(plants + [stranger]):
            for m, moment in enumerate(MOMENTS):
                capture = Capture(project_id=plant.project_id, plant_id=plant.id, source=CaptureSource.cloud,
                                  captured_at=moment)
                db.add(capture)
                db.flush()
                job_id = None
                if p == 0:
                    job = Job(project_id=plant.project_id, capture_id=capture.id, stages=["traits"],
                              state=JobState.succeeded, queue="traits")
                    db.add(job)
                    db.flush()
                    job_id = job.id
                for trait, element, value, unit in (("plant_height", 0, 0.1 + 0.01 * m + 0.1 * p, "m"),
                                                    ("internode_lengths", 1, 0.021 + 0.001 * m, "m"),
                                                    ("internode_lengths", 0, 1 / 3 + m, "m"),
                                                    ("total_leaf_area", 0, 1e-5 * (m + 1), "m2")):
                    db.add(Observation(project_id=plant.project_id, plant_id=plant.id, capture_id=capture.id,
                                       job_id=job_id, captured_at=moment, trait=trait, element=element,
                                       value=value, unit=unit))
                    if plant is not stranger:
                        values[(plant.id, trait, element, m)] = (value, unit, capture.id, job_id)
        ids = {"project": project.id, "plants": [plant.id for plant in plants]}
    return ids, values


def expected(project_id: int, values: dict, keep=lambda key: True) -> dict:
    series = {}
    for (plant_id, trait, element, m), (value, unit, capture_id, job_id) in values.items():
        if keep((plant_id, trait, element, m)):
            series.setdefault((plant_id, trait, element), []).append((m, value, unit, capture_id, job_id))
    out = []
    for (plant_id, trait, element) in sorted(series):
        points = sorted(series[(plant_id, trait, element)], key=lambda point: IN_TIME.index(point[0]))
        out.append({"plant_id": plant_id, "trait": trait, "element": element, "unit": points[0][2],
                    "points": [{"captured_at": TEXTS[m], "value": value, "capture_id": capture_id, "job_id": job_id}
                               for m, value, _, capture_id, job_id in points]})
    return {"project_id": project_id, "series": out}


def served(sessions, query: SeriesQuery, **kwargs) -> dict:
    with sessions() as db:
        document = json.loads(series_json(db, query, **kwargs))
    codes = {}
    for item in document["series"]:
        codes[item["plant_id"]] = item.pop("plant_code")
    document["codes"] = codes
    return document


def test_the_document_holds_every_value_in_order_with_its_capture_and_job(sessions, seeded):
    ids, values = seeded
    document = served(sessions, SeriesQuery(ids["project"]))
    codes = document.pop("codes")
    assert document == expected(ids["project"], values)
    assert codes == dict(zip(ids["plants"], ["10-54", 'row "A"/1']))  # quotes and slashes survive


def test_filters_by_trait_plant_and_inclusive_time_window(sessions, seeded):
    ids, values = seeded
    first, second = ids["plants"]
    one = served(sessions, SeriesQuery(ids["project"], plant_ids=(second,), traits=("internode_lengths",)))
    one.pop("codes")
    assert one == expected(ids["project"], values, lambda k: k[0] == second and k[1] == "internode_lengths")
    window = served(sessions, SeriesQuery(ids["project"], traits=("plant_height",),
                                          start=MOMENTS[2], end=datetime(2026, 5, 15, 11, tzinfo=timezone(
                                              timedelta(hours=2)))))  # 09:00 UTC: the last capture, inclusive
    window.pop("codes")
    assert window == expected(ids["project"], values, lambda k: k[1] == "plant_height" and k[3] in (0, 2))
    nothing = served(sessions, SeriesQuery(ids["project"], traits=("plant_width",)))
    assert nothing["series"] == []


def test_too_many_values_are_refused(sessions, seeded):
    ids, values = seeded
    with sessions() as db:
        with pytest.raises(PhenoMVSError, match="narrow the query"):
            series_json(db, SeriesQuery(ids["project"]), max_rows=len(values) - 1)
        assert json.loads(series_json(db, SeriesQuery(ids["project"]), max_rows=len(values)))["series"]
        with pytest.raises(PhenoMVSError, match="later than"):
            series_json(db, SeriesQuery(ids["project"], start=MOMENTS[0], end=MOMENTS[1]))
