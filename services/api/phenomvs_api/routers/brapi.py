"""A read-only BrAPI v2.1 subset over the same data, mounted at ``/brapi/v2``.

Mapping: a project is both the BrAPI trial and its one study (``trialDbId`` = ``studyDbId`` = project id);
a plant is an observation unit at level ``plant`` whose greenhouse row and column are the position
coordinates (``GRID_ROW`` / ``GRID_COL``); a stored trait value is an observation whose
``observationVariableDbId`` is the TRAITS.md key and whose ``observationTimeStamp`` is the capture time.
List traits and per-organ values (``internode_lengths``, ``leaves.length``) give one observation per element,
its index in ``additionalInfo.element``. The same API keys (Bearer) apply; a caller sees only the projects it is
a member of (all, for a superuser); a study of another project is simply absent, as it would be if unknown.
Pages are 0-based (``page``, ``pageSize``) as BrAPI specifies.
"""

from __future__ import annotations

import csv
import io
import math
from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy import false, func, select
from sqlalchemy.orm import Session

from phenomvs.store.models import Membership, Observation, Plant, Project, User
from phenomvs.store.times import as_utc, iso_utc
from phenomvs_api.brapi_variables import BY_KEY, VARIABLES, brapi_variable, value_text
from phenomvs_api.deps import DB, CurrentCaller
from phenomvs_api.errors import ApiError, responses

BRAPI_VERSION = "2.1"
BRAPI_PREFIX = "/brapi/v2"
router = APIRouter(prefix=BRAPI_PREFIX, tags=["brapi"], responses=responses(401, 422))
MAX_PAGE_SIZE = 10_000
#: Most observations one ``observations/table`` answer is built from (narrow by study, unit or variable).
MAX_TABLE_VALUES = 200_000

Page = Annotated[int, Query(ge=0, description="0-based page number")]
PageSize = Annotated[int, Query(ge=1, le=MAX_PAGE_SIZE, description="items per page")]
Text = Annotated[str | None, Query(max_length=200)]
TABLE_TYPES = {"application/json", "text/csv", "text/tsv"}


# ------------------------------------------------------------------ envelope and scoping

def envelope(result: dict, *, page: int = 0, page_size: int = 0, total: int | None = None,
             messages: list[str] | None = None) -> dict:
    """The BrAPI response: ``metadata`` (pagination, status, datafiles) around ``result``."""
    pagination = None
    if total is not None:
        pagination = {"currentPage": page, "pageSize": page_size, "totalCount": total,
                      "totalPages": math.ceil(total / page_size) if page_size else 0}
    status = [{"message": m, "messageType": "INFO"} for m in (messages or [])]
    return {"@context": ["https://brapi.org/jsonld/context/metadata.jsonld"],
            "metadata": {"datafiles": [], "pagination": pagination, "status": status}, "result": result}


def visible_projects(db: Session, user: User, study: str | None, trial: str | None) -> list[int]:
    """Ids of the projects the caller may read, narrowed to the asked ``studyDbId`` / ``trialDbId``."""
    if user.is_superuser:
        ids = list(db.scalars(select(Project.id)))
    else:
        ids = list(db.scalars(select(Membership.project_id).where(Membership.user_id == user.id)))
    for wanted in (study, trial):
        if wanted is not None:
            ids = [i for i in ids if str(i) == wanted.strip()]
    return sorted(ids)


def _int_ids(text: str | None) -> list[int] | None:
    """A DbId filter (comma-separated allowed) as integers; non-numeric ids match nothing."""
    if text is None:
        return None
    return [int(part) for part in text.split(",") if part.strip().isdigit()]


def _project_names(db: Session, ids: list[int]) -> dict[int, str]:
    return {i: n for i, n in db.execute(select(Project.id, Project.name).where(Project.id.in_(ids)))} if ids else {}


# ------------------------------------------------------------------ serverinfo

_CALLS = ("serverinfo", "observationunits", "variables", "observations", "observations/table")


@router.get("/serverinfo", summary="BrAPI: the calls this server implements")
def serverinfo(who: CurrentCaller):
    calls = [{"service": service, "methods": ["GET"], "versions": [BRAPI_VERSION],
              "contentTypes": ["application/json"],
              "dataTypes": sorted(TABLE_TYPES) if service == "observations/table" else ["application/json"]}
             for service in _CALLS]
    return envelope({"calls": calls, "serverName": "PhenoMVS",
                     "serverDescription": "3D plant phenotyping from photos: trait observations of greenhouse "
                                          "plants (read-only BrAPI v2 subset)",
                     "organizationName": "PhenoMVS", "organizationURL": None, "contactEmail": None,
                     "documentationURL": None, "location": None})


# ------------------------------------------------------------------ observation units (plants)

def _unit(plant: Plant, project_name: str) -> dict:
    position = {"entryType": "TEST",
                "observationLevel": {"levelName": "plant", "levelOrder": 0, "levelCode": plant.code},
                "observationLevelRelationships": [],
                "positionCoordinateX": None if plant.column is None else str(plant.column),
                "positionCoordinateXType": "GRID_COL",
                "positionCoordinateY": None if plant.row is None else str(plant.row),
                "positionCoordinateYType": "GRID_ROW",
                "geoCoordinates": None}
    info = {k: v for k, v in (("species", plant.species), ("cultivar", plant.cultivar)) if v}
    study = str(plant.project_id)
    return {"observationUnitDbId": str(plant.id), "observationUnitName": plant.code,
            "observationUnitPUI": None, "germplasmDbId": None, "germplasmName": plant.cultivar,
            "studyDbId": study, "studyName": project_name, "trialDbId": study, "trialName": project_name,
            "programDbId": None, "locationDbId": None, "observationUnitPosition": position,
            "additionalInfo": info, "externalReferences": [], "treatments": [], "observations": []}


@router.get("/observationunits", summary="BrAPI: observation units (plants)")
def observationunits(who: CurrentCaller, db: DB, studyDbId: Text = None, trialDbId: Text = None,
                     observationUnitDbId: Text = None, observationUnitName: Text = None,
                     observationLevel: Text = None, page: Page = 0, pageSize: PageSize = 1000):
    projects = visible_projects(db, who.user, studyDbId, trialDbId)
    statement = select(Plant).where(Plant.project_id.in_(projects))
    if (ids := _int_ids(observationUnitDbId)) is not None:
        statement = statement.where(Plant.id.in_(ids))
    if observationUnitName is not None:
        statement = statement.where(Plant.code == observationUnitName)
    if observationLevel is not None and observationLevel != "plant":
        statement = statement.where(false())
    total = db.scalar(select(func.count()).select_from(statement.subquery()))
    plants = db.scalars(statement.order_by(Plant.id).offset(page * pageSize).limit(pageSize))
    names = _project_names(db, projects)
    return envelope({"data": [_unit(p, names[p.project_id]) for p in plants]}, page=page, page_size=pageSize,
                    total=total)


# ------------------------------------------------------------------ variables

@router.get("/variables", summary="BrAPI: observation variables (every trait of TRAITS.md)")
def variables(who: CurrentCaller, db: DB, observationVariableDbId: Text = None, observationVariableName: Text = None,
              traitClass: Text = None, studyDbId: Text = None, trialDbId: Text = None, page: Page = 0,
              pageSize: PageSize = 1000):
    chosen = list(VARIABLES)
    if observationVariableDbId is not None:
        wanted = set(observationVariableDbId.split(","))
        chosen = [v for v in chosen if v.key in wanted]
    if observationVariableName is not None:
        chosen = [v for v in chosen if v.key == observationVariableName]
    if traitClass is not None and traitClass != "Morphological":
        chosen = []
    if studyDbId is not None or trialDbId is not None:  # the variables observed in that study
        projects = visible_projects(db, who.user, studyDbId, trialDbId)
        observed = set(db.scalars(select(Observation.trait).where(Observation.project_id.in_(projects)).distinct()))
        chosen = [v for v in chosen if v.key in observed]
    window = chosen[page * pageSize:(page + 1) * pageSize]
    return envelope({"data": [brapi_variable(v) for v in window]}, page=page, page_size=pageSize, total=len(chosen))


# ------------------------------------------------------------------ observations

def _observation_statement(db: Session, who, studyDbId, trialDbId, observationDbId, observationUnitDbId,
                           observationVariableDbId, seasonDbId, start, end):
    o = Observation.__table__.c
    projects = visible_projects(db, who.user, studyDbId, trialDbId)
    statement = (select(o.id, o.project_id, o.plant_id, Plant.code, Plant.cultivar, o.capture_id, o.trait, o.element,
                        o.captured_at, o.value, o.unit)
                 .join(Plant, Plant.id == o.plant_id).where(o.project_id.in_(projects)))
    if (ids := _int_ids(observationDbId)) is not None:
        statement = statement.where(o.id.in_(ids))
    if (ids := _int_ids(observationUnitDbId)) is not None:
        statement = statement.where(o.plant_id.in_(ids))
    if observationVariableDbId is not None:
        statement = statement.where(o.trait.in_(observationVariableDbId.split(",")))
    if seasonDbId is not None:
        if not seasonDbId.isdigit():
            raise ApiError(422, "invalid_request", "seasonDbId is the year of the capture, e.g. 2026")
        year = int(seasonDbId)
        start = max(filter(None, [as_utc(start), as_utc(datetime(year, 1, 1))]))
        end = min(filter(None, [as_utc(end), as_utc(datetime(year, 12, 31, 23, 59, 59, 999999))]))
    if start is not None:
        statement = statement.where(o.captured_at >= as_utc(start))
    if end is not None:
        statement = statement.where(o.captured_at <= as_utc(end))
    return statement, projects


def _observation(row, project_names: dict[int, str]) -> dict:
    year = as_utc(row.captured_at).year
    return {"observationDbId": str(row.id), "observationUnitDbId": str(row.plant_id),
            "observationUnitName": row.code, "observationVariableDbId": row.trait,
            "observationVariableName": row.trait, "observationTimeStamp": iso_utc(row.captured_at),
            "value": value_text(row.value, row.unit), "germplasmDbId": None, "germplasmName": row.cultivar,
            "studyDbId": str(row.project_id), "collector": "PhenoMVS", "uploadedBy": None,
            "season": {"seasonDbId": str(year), "seasonName": str(year), "year": year},
            "geoCoordinates": None, "externalReferences": [],
            "additionalInfo": {"element": str(row.element), "unit": row.unit, "captureId": str(row.capture_id),
                               "studyName": project_names.get(row.project_id, "")}}


ObsTime = Annotated[datetime | None, Query(description="ISO 8601, inclusive")]


@router.get("/observations", summary="BrAPI: observations (trait values; observationTimeStamp = capture time)")
def observations(who: CurrentCaller, db: DB, studyDbId: Text = None, trialDbId: Text = None,
                 observationDbId: Text = None, observationUnitDbId: Text = None, observationVariableDbId: Text = None,
                 seasonDbId: Text = None, observationTimeStampRangeStart: ObsTime = None,
                 observationTimeStampRangeEnd: ObsTime = None, page: Page = 0, pageSize: PageSize = 1000):
    statement, projects = _observation_statement(
        db, who, studyDbId, trialDbId, observationDbId, observationUnitDbId, observationVariableDbId, seasonDbId,
        observationTimeStampRangeStart, observationTimeStampRangeEnd)
    total = db.scalar(select(func.count()).select_from(statement.subquery()))
    rows = db.execute(statement.order_by(Observation.id).offset(page * pageSize).limit(pageSize))
    names = _project_names(db, projects)
    return envelope({"data": [_observation(r, names) for r in rows]}, page=page, page_size=pageSize, total=total)


TABLE_HEADER = ["observationUnitDbId", "observationUnitName", "studyDbId", "studyName", "germplasmName",
                "positionCoordinateX", "positionCoordinateY", "year", "observationTimeStamp"]


def _table_format(request: Request) -> str:
    accept = request.headers.get("accept", "application/json")
    for media in ("text/csv", "text/tsv"):
        if media in accept:
            return media
    if "application/json" in accept or "*/*" in accept or not accept.strip():
        return "application/json"
    raise ApiError(406, "not_acceptable", "observations/table answers application/json, text/csv or text/tsv")


@router.get("/observations/table", summary="BrAPI: observations as a table (a row per plant and capture time)",
            responses=responses(406))
def observations_table(request: Request, who: CurrentCaller, db: DB, studyDbId: Text = None, trialDbId: Text = None,
                       observationUnitDbId: Text = None, observationVariableDbId: Text = None,
                       seasonDbId: Text = None, observationTimeStampRangeStart: ObsTime = None,
                       observationTimeStampRangeEnd: ObsTime = None, page: Page = 0, pageSize: PageSize = 1000):
    media = _table_format(request)
    statement, projects = _observation_statement(
        db, who, studyDbId, trialDbId, None, observationUnitDbId, observationVariableDbId, seasonDbId,
        observationTimeStampRangeStart, observationTimeStampRangeEnd)
    o = Observation.__table__.c
    values = list(db.execute(statement.order_by(o.plant_id, o.captured_at, o.capture_id, o.trait, o.element)
                             .limit(MAX_TABLE_VALUES + 1)))
    if len(values) > MAX_TABLE_VALUES:
        raise ApiError(422, "too_many_values", f"more than {MAX_TABLE_VALUES} values match; narrow the table by "
                       "studyDbId, observationUnitDbId, observationVariableDbId or time")
    present = {v.trait for v in values}
    columns = [v.key for v in VARIABLES if v.key in present] + sorted(present - set(BY_KEY))
    index = {key: i for i, key in enumerate(columns)}
    # One row per plant and capture; several elements of a list trait join with ";" in element order.
    rows: dict[tuple[int, int], dict] = {}
    for value in values:
        row = rows.setdefault((value.plant_id, value.capture_id), {"first": value, "cells": [[] for _ in columns]})
        row["cells"][index[value.trait]].append(value_text(value.value, value.unit))
    plants = {p.id: p for p in db.scalars(select(Plant).where(Plant.id.in_({k[0] for k in rows})))} if rows else {}
    names = _project_names(db, projects)
    ordered = list(rows.values())
    window = ordered[page * pageSize:(page + 1) * pageSize]
    data = []
    for row in window:
        first, plant = row["first"], plants[row["first"].plant_id]
        head = [str(plant.id), plant.code, str(plant.project_id), names.get(plant.project_id, ""),
                plant.cultivar or "", "" if plant.column is None else str(plant.column),
                "" if plant.row is None else str(plant.row), str(as_utc(first.captured_at).year),
                iso_utc(first.captured_at)]
        data.append(head + [";".join(cell) for cell in row["cells"]])
    if media != "application/json":
        buffer = io.StringIO()
        writer = csv.writer(buffer, delimiter="," if media == "text/csv" else "\t", lineterminator="\n")
        writer.writerow(TABLE_HEADER + columns)
        writer.writerows(data)
        return Response(buffer.getvalue(), media_type=f"{media}; charset=utf-8")
    result = {"headerRow": TABLE_HEADER,
              "observationVariables": [{"observationVariableDbId": c, "observationVariableName": c} for c in columns],
              "data": data}
    return JSONResponse(envelope(result, page=page, page_size=pageSize, total=len(ordered)))
