"""Growth: a plant's series, rates and fitted curve; groups split by the environment compared; yields.

The observations are the service's own (``observations`` rows written by the traits stage, scalar
traits of TRAITS.md); the environment at each plant comes from the maps of the project's readings.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.observations import OBSERVABLE
from phenomvs.report import to_jsonable
from phenomvs.store import growth_store
from phenomvs.store.access import get_in_project
from phenomvs.store.growth_models import YieldRecord
from phenomvs.store.models import Plant
from phenomvs_api.deps import DB, Member, Paging, Viewer, paginate
from phenomvs_api.errors import responses
from phenomvs_api.growth_schemas import CompareOut
from phenomvs_api.routers.environment import (
    PNG,
    FormatParam,
    FromParam,
    GrowthUploadOut,
    MethodParam,
    ToParam,
    delete_growth_upload,
    environment_maps,
    import_plant_table,
    map_options,
    png_response,
    table_upload_spec,
)
from phenomvs_api.schemas import Page, Utc

router = APIRouter(prefix="/projects/{project_id}", tags=["growth"], responses=responses(400, 401, 404, 422))

TraitParam = Annotated[str, Query(max_length=64, description="a scalar trait key of TRAITS.md, e.g. plant_height")]
ModelParam = Annotated[Literal["auto", "logistic", "gompertz"],
                       Query(description="auto: both fitted, the lower AICc kept")]


class GrowthPlantOut(BaseModel):
    plant_id: int
    plant_code: str
    trait: str
    unit: str
    origin: str = Field(description="time 0 of days: the plant's first capture (ISO UTC)")
    captured_at: list[str]
    days: list[float]
    values: list[float]
    rates: dict[str, list[float | None]] = Field(description="between consecutive captures: interval_start, "
                                                             "interval_end (days), absolute (unit/day), relative "
                                                             "(1/day)")
    fit: dict[str, Any] = Field(description="best (logistic, gompertz or null), reason when no curve fits, and "
                                            "per model: params K (unit), r (1/day), t0 (day), their standard "
                                            "errors, r2, rmse, aicc, n")


class YieldOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    upload_id: int
    plant_id: int
    harvested_at: Utc | None = Field(None, description="null: a season total")
    fruit_count: int | None
    fruit_weight: float | None = Field(None, description="kg")


def _trait(trait: str) -> str:
    if trait not in OBSERVABLE:
        raise PhenoMVSError(f"unknown trait {trait!r}: a scalar key of TRAITS.md such as plant_height")
    return trait


@router.get("/growth/plants/{plant_id}", response_model=GrowthPlantOut, responses=PNG,
            summary="A plant's series of a trait: growth rates between captures and a logistic/Gompertz curve")
def plant_growth(plant_id: int, access: Viewer, db: DB, trait: TraitParam = "plant_height",
                 model: ModelParam = "auto", format: FormatParam = "json"):
    from phenomvs.growth.curves import cohort_series, fit_cohort
    from phenomvs.growth.figures import growth_png

    plant = get_in_project(db, Plant, plant_id, access.project.id, "plant")
    obs = growth_store.project_observations(db, access.project.id, traits=[_trait(trait)], plant_ids=[plant.id])
    if obs is None:
        raise PhenoMVSError(f"plant {plant.code} has no observations of {trait} yet")
    fits = fit_cohort(obs, trait, model)
    if format == "png":
        return png_response(growth_png(obs, trait, fits), f"plant-{plant.id}-{trait}.png")
    series = cohort_series(obs, trait)
    s = series["plants"][plant.code]
    out = {"plant_id": plant.id, "plant_code": plant.code, "trait": trait, "unit": OBSERVABLE[trait],
           "origin": series["origin"], "captured_at": s["captured_at"], "days": s["days"], "values": s["values"],
           "rates": s["rates"], "fit": fits[plant.code].as_dict()}
    return JSONResponse(to_jsonable(out, digits=12))


@router.get("/growth/compare", response_model=CompareOut, responses=PNG,
            summary="Growth (and yield) of plants split by an environmental variable: groups, mean curves, "
                    "difference, test statistic, correlations",
            description="Plants with observations of `trait` are split by the value of `variable` at their place "
                        "(the map of the readings in the window): above and below the median, or at/above and "
                        "below `threshold`. Answers the groups, each group's mean curve on the capture days and "
                        "the difference with a test per day, Welch's t (or Mann–Whitney U) on the final value and "
                        "on the mean rate, Pearson and Spearman correlations of both with every variable, and the "
                        "same for the yields when the project has yield records. Observed plants whose code is "
                        "not a row-column place of the layout (a control plant) are left out and listed in "
                        "`skipped`; `plants` narrows the comparison to some plants.")
def growth_compare(access: Viewer, db: DB,
                   variable: Annotated[str, Query(max_length=64, description="the variable that splits the plants")],
                   trait: TraitParam = "plant_height",
                   split: Annotated[Literal["median", "threshold"], Query(description="median, or threshold")]
                   = "median",
                   threshold: Annotated[float | None, Query(description="with split=threshold: high = at or above, "
                                                            "in the variable's unit")] = None,
                   test: Annotated[Literal["welch", "mannwhitney"], Query()] = "welch",
                   plants: Annotated[str | None, Query(max_length=10_000, description="comma-separated plant codes "
                                                       "to compare (default every observed plant)")] = None,
                   from_: FromParam = None, to: ToParam = None, method: MethodParam = "idw",
                   format: FormatParam = "json"):
    from phenomvs.growth.compare import compare, placed_plants
    from phenomvs.growth.curves import fit_cohort
    from phenomvs.growth.figures import growth_png
    from phenomvs.growth.maps import plant_environment

    if split == "threshold" and threshold is None:
        raise PhenoMVSError("split=threshold needs threshold=NUMBER (in the variable's unit)")
    layout = growth_store.require_layout(access.project)
    obs = growth_store.project_observations(db, access.project.id, traits=[_trait(trait)])
    if obs is None:
        raise PhenoMVSError(f"no observations of {trait} in project {access.project.id} yet")
    obs, skipped = placed_plants(obs, layout.codes(), plants.split(",") if plants is not None else None)
    readings, maps = environment_maps(db, access.project, layout, None, from_, to,
                                      map_options(method, "mean", None, 2.0, None, "exponential"))
    if variable not in readings.units:
        raise PhenoMVSError(f"no readings of {variable}; the readings have {', '.join(readings.variables())}")
    yields = growth_store.project_yields(db, access.project.id)
    if yields is not None and plants is not None:  # the yields of the plants asked for, like their growth
        yields = yields.subset(plants=obs.plants())
    result = compare(obs, plant_environment(maps), variable, trait, split=threshold if split == "threshold"
                     else "median", test=test, yields=yields)
    result["units"] = {**readings.units, trait: OBSERVABLE[trait]}
    result["skipped"] = skipped
    if format == "png":
        return png_response(growth_png(obs, trait, fit_cohort(obs, trait), comparison=result),
                            f"compare-{trait}-{variable}.png")
    return JSONResponse(to_jsonable(result, digits=12))


# ----------------------------------------------------------------- yields


@router.post("/yields", status_code=201, response_model=GrowthUploadOut, responses=responses(403, 413, 415),
             summary="Upload yield records (CSV or JSON): fruit count and weight per plant, all or nothing",
             description="Wide `plant, fruit_count, fruit_weight[g]` (optional `harvested_at`), or the observation "
                         "form with traits `fruit_count` / `fruit_weight`. Plants are codes of the project's plants. "
                         "A bad upload answers 422 with every bad record in `detail.problems` and stores nothing.",
             openapi_extra=table_upload_spec("plant,harvested_at,fruit_count,fruit_weight[g]\n"
                                             "1-1,2026-07-01,24,2150\n"))
async def upload_yields(request: Request, access: Member, db: DB,
                        timezone: Annotated[str | None, Query(max_length=64)] = None):
    from phenomvs.growth import parse_yield

    return await import_plant_table(request, access, db,
                                    lambda source, name: parse_yield(source, timezone=timezone, name=name),
                                    growth_store.store_yields, timezone)


@router.delete("/yields/uploads/{upload_id}", status_code=204, responses=responses(403),
               summary="Delete an import of yield records with all its records")
def delete_yields_upload(upload_id: int, access: Member, db: DB):
    delete_growth_upload(db, upload_id, access.project.id, "yields")
    return Response(status_code=204)


@router.get("/yields", summary="List yield records", response_model=Page[YieldOut])
def list_yields(access: Viewer, db: DB, page: Paging,
                plant_id: Annotated[int | None, Query(description="only this plant's")] = None):
    statement = select(YieldRecord).where(YieldRecord.project_id == access.project.id)
    if plant_id is not None:
        statement = statement.where(YieldRecord.plant_id == plant_id)
    rows, cursor = paginate(db, statement, YieldRecord.id, page)
    return Page(items=[YieldOut.model_validate(r) for r in rows], next_cursor=cursor)
