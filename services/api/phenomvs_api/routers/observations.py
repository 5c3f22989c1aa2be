"""Results: a job's traits (the TRAITS.md result object) and trait time series, as JSON or CSV."""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from phenomvs.errors import PhenoMVSError
from phenomvs.store.access import NotFound, ProjectAccess, get_in_project
from phenomvs.store.fastread import read_plant_series
from phenomvs.store.models import Artifact, Job, Observation, Plant, Role
from phenomvs.store.series import SeriesQuery, csv_lines, observation_rows, series_json
from phenomvs.traits.result import TRAIT_KEYS
from phenomvs_api.deps import DB, Viewer, fast_read, fast_reads, in_one_trip, storage
from phenomvs_api.errors import responses
from phenomvs_api.schemas import SeriesOut

router = APIRouter(tags=["results"], responses=responses(400, 401, 404, 422))
RESULT_NAMES = ("traits.json", "fruit.json")
TraitParam = Annotated[list[str] | None, Query(description="trait key(s) of TRAITS.md, e.g. plant_height (repeat)",
                                               max_length=50)]
FromParam = Annotated[datetime | None, Query(alias="from", description="captured at or after (ISO 8601)")]
ToParam = Annotated[datetime | None, Query(description="captured at or before (ISO 8601)")]
FormatParam = Annotated[Literal["json", "csv"] | None, Query(description="json or csv (else from Accept)")]

_CSV_RESPONSE = {200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                       "description": "JSON series, or CSV rows (format=csv or Accept: text/csv)"}}


@router.get("/projects/{project_id}/jobs/{job_id}/traits", summary="A job's traits: the TRAITS.md result object",
            response_model=dict[str, Any])
def job_traits(job_id: int, request: Request, access: Viewer, db: DB):
    job = get_in_project(db, Job, job_id, access.project.id, "job")
    artifact = db.scalar(select(Artifact).where(Artifact.job_id == job.id, Artifact.name.in_(RESULT_NAMES))
                         .order_by(Artifact.id.desc()).limit(1))
    if artifact is None:
        raise NotFound(f"job {job.id} has no traits yet (it is {job.state.value})")
    try:
        return json.loads(storage(request).read_bytes(artifact.path))
    except (OSError, ValueError):  # FileNotFoundError is an OSError
        raise NotFound(f"the traits file of job {job.id} is missing or unreadable") from None


def _known_trait(trait: str) -> bool:
    """A trait of TRAITS.md, or a field of one (``leaves.length``)."""
    return trait in TRAIT_KEYS or trait.split(".", 1)[0] in TRAIT_KEYS


def _check_traits(db, project_id: int, traits: list[str] | None) -> tuple[str, ...] | None:
    """Refuse a trait that neither TRAITS.md nor this project's observations know (a typo, most likely)."""
    if not traits:
        return None
    for trait in traits:
        if not _known_trait(trait) and db.scalar(select(Observation.id).where(Observation.project_id == project_id,
                                                                Observation.trait == trait).limit(1)) is None:
            raise PhenoMVSError(f"unknown trait {trait!r}; traits are {', '.join(TRAIT_KEYS)}")
    return tuple(traits)


def _wants_csv(request: Request, fmt: str | None) -> bool:
    if fmt is not None:
        return fmt == "csv"
    accept = request.headers.get("accept", "")
    return "text/csv" in accept and "application/json" not in accept


def _series(request: Request, fmt: str | None, filename: str, rows_or_json):
    """The series as CSV (``rows_or_json`` are :func:`observation_rows`) or JSON (the bytes of :func:`series_json`,
    sent as built: the response model documents it, but validating 10^5 points through pydantic would cost
    seconds)."""
    if _wants_csv(request, fmt):
        return StreamingResponse(csv_lines(rows_or_json), media_type="text/csv; charset=utf-8",
                                 headers={"Content-Disposition": f'attachment; filename="{filename}.csv"'})
    return Response(rows_or_json, media_type="application/json")


def _read_series(request: Request, fmt: str | None, query_of: Callable[[Session, ProjectAccess], SeriesQuery]):
    """The work of a series route, for :func:`~phenomvs_api.deps.in_one_trip`: the query's rows or JSON."""
    csv_wanted = _wants_csv(request, fmt)

    def read(db: Session, access: ProjectAccess):
        query = query_of(db, access)
        return observation_rows(db, query) if csv_wanted else series_json(db, query)

    return read


@router.get("/projects/{project_id}/plants/{plant_id}/series", summary="Trait time series of one plant",
            response_model=SeriesOut, responses=_CSV_RESPONSE)
async def plant_series(project_id: int, plant_id: int, request: Request, trait: TraitParam = None,
                       from_: FromParam = None, to: ToParam = None, format: FormatParam = None):
    # Polled by dashboards beside the job status. On PostgreSQL, for JSON of TRAITS.md's traits, the key, role and
    # plant in one prepared statement and the series in a second (phenomvs.store.fastread), on the event loop;
    # else the role check and the query in one worker-thread trip.
    if fast_reads(request) is not None and not _wants_csv(request, format) and all(map(_known_trait, trait or ())):
        query = SeriesQuery(project_id, traits=tuple(trait) if trait else None, start=from_, end=to)
        body = await fast_read(request, read_plant_series, project_id, plant_id, query)
        return Response(body, media_type="application/json")

    def query_of(db: Session, access: ProjectAccess) -> SeriesQuery:
        plant = get_in_project(db, Plant, plant_id, access.project.id, "plant")
        return SeriesQuery(access.project.id, plant_ids=(plant.id,),
                           traits=_check_traits(db, access.project.id, trait), start=from_, end=to)

    body = await in_one_trip(request, project_id, Role.viewer, _read_series(request, format, query_of))
    return _series(request, format, f"plant-{plant_id}-series", body)


@router.get("/projects/{project_id}/series", summary="Trait time series of every plant in the project",
            response_model=SeriesOut, responses=_CSV_RESPONSE)
async def project_series(project_id: int, request: Request, trait: TraitParam = None,
                         plant_id: Annotated[list[int] | None, Query(description="only these plants (repeat)",
                                                                     max_length=1000)] = None,
                         from_: FromParam = None, to: ToParam = None, format: FormatParam = None):
    def query_of(db: Session, access: ProjectAccess) -> SeriesQuery:
        return SeriesQuery(access.project.id, plant_ids=tuple(plant_id) if plant_id else None,
                           traits=_check_traits(db, access.project.id, trait), start=from_, end=to)

    body = await in_one_trip(request, project_id, Role.viewer, _read_series(request, format, query_of))
    return _series(request, format, f"project-{project_id}-series", body)
