"""Greenhouse environment: the layout, sensor readings (all-or-nothing uploads), maps and the choice of plants.

Everything is computed by :mod:`phenomvs.growth` on the rows of :mod:`phenomvs.store.growth_store`; this
module only receives, checks roles and answers. Uploaded tables (readings here, yields and manual
measurements in the sibling routers) come as CSV or JSON, in the body or as one multipart file, and
are validated whole: one bad record and nothing is stored, the 422 lists every bad record.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import delete, select

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.layout import Layout, parse_code, plant_code
from phenomvs.growth.tables import UploadError, check_moment, load_records
from phenomvs.report import to_jsonable
from phenomvs.store import growth_store
from phenomvs.store.growth_models import EnvironmentReading, GrowthUpload
from phenomvs.store.uploads import UploadRejected
from phenomvs_api import streaming
from phenomvs_api.deps import DB, Member, Paging, Viewer, paginate, settings, storage
from phenomvs_api.errors import ApiError, responses
from phenomvs_api.idempotency import created, idempotency, request_digest
from phenomvs_api.schemas import Page, Utc

router = APIRouter(prefix="/projects/{project_id}", tags=["environment"], responses=responses(400, 401, 404, 422))

#: Raw bodies: the file name (and so the format) their Content-Type stands for.
TABLE_TYPES = {"application/json": "upload.json", "text/csv": "upload.csv", "text/plain": "upload.csv",
               "text/tab-separated-values": "upload.tsv"}
PNG = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
             "description": "JSON, or a PNG with format=png"}}


def table_upload_spec(example: str) -> dict:
    """``openapi_extra`` of a table upload: CSV or JSON body, or one multipart file."""
    return {
        "requestBody": {"required": True, "content": {
            "text/csv": {"schema": {"type": "string"}, "example": example},
            "application/json": {"schema": {"oneOf": [{"type": "array", "items": {"type": "object"}},
                                                      {"type": "object"}]}},
            "multipart/form-data": {"schema": {"type": "object", "properties": {
                "file": {"type": "string", "format": "binary", "description": "one .csv, .tsv or .json file"}}}},
        }},
        "parameters": [{"name": "Idempotency-Key", "in": "header", "required": False, "schema": {"type": "string"}}],
    }


# ----------------------------------------------------------------- bodies


class LandmarkModel(BaseModel):
    name: str = Field(min_length=1, max_length=120)
    kind: str = Field("", max_length=40, description="vent, fan, wet_curtain, reservoir ... (free word)")
    points: list[tuple[float, float]] = Field(min_length=1, max_length=1000,
                                              description="[[x, y], ...] metres: one point or a polyline")


class LayoutModel(BaseModel):
    """The greenhouse: plant ``r-c`` stands at ``origin + (c-1) plant_spacing u + (r-1) row_spacing v``, ``u``
    along the rows at ``orientation_deg`` counter-clockwise from x (see phenomvs.growth.layout)."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field("", max_length=200)
    rows: int = Field(ge=1, le=10_000, description="rows x columns at most 100000 plant positions")
    columns: int = Field(ge=1, le=10_000)
    row_spacing: float = Field(gt=0, description="metres between two rows")
    plant_spacing: float = Field(gt=0, description="metres between two plants of a row")
    origin: tuple[float, float] = Field((0.0, 0.0), description="position of plant 1-1, metres")
    orientation_deg: float = Field(0.0, description="direction of the rows, degrees counter-clockwise from x")
    landmarks: list[LandmarkModel] = Field(default_factory=list, max_length=1000)


class GrowthUploadOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    project_id: int
    kind: str = Field(description="readings, yields or manual")
    name: str = Field(description="the uploaded file's name (upload.csv / upload.json for a raw body)")
    records: int = Field(description="records in the upload")
    rows: int = Field(description="rows stored (a wide record of 3 variables is 3 readings)")
    summary: dict[str, Any] | None
    created_by: int | None
    created_at: Utc


class ReadingOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    upload_id: int
    sensor: str
    x: float = Field(description="metres on the floor plan (in the current layout)")
    y: float
    row: float | None = Field(None, description="layout row (fractional between plants)")
    column: float | None
    by_layout: bool | None = Field(None, description="true: the upload located it by row/column (or plant), so x/y "
                                                     "are those of that place in the current layout")
    measured_at: Utc
    variable: str
    value: float = Field(description="in the canonical unit (°C, %, lx ...)")
    unit: str


class SensorOut(BaseModel):
    name: str
    x: float
    y: float
    value: float
    readings: int


class MapOut(BaseModel):
    variable: str
    unit: str
    method: str
    options: dict[str, Any]
    window: dict[str, Any] = Field(description="start, end (ISO UTC) and the statistic of each sensor's readings")
    resolution: float = Field(description="the grid step used, metres: the one asked, coarsened so that the "
                                          "longer side has at most 250 cells")
    x: list[float] = Field(description="grid column centres, metres")
    y: list[float] = Field(description="grid row centres, metres")
    grid: list[list[float]] = Field(description="grid[i][j] is the value at (x[j], y[i])")
    range: dict[str, float]
    plants: dict[str, float] = Field(description="the value at every plant of the layout, by code")
    sensors: list[SensorOut]
    leave_one_out: dict[str, float | int | None] = Field(description="rmse and mae (unit) predicting each sensor "
                                                                     "from the others, and n")


class ChoiceOut(BaseModel):
    rank: int
    code: str
    plant_id: int | None = Field(None, description="the project's plant with this code, if registered")
    values: dict[str, float]
    z: dict[str, float]
    distance_sd: float
    nearest_chosen: str | None
    reason: str


class SelectionOut(BaseModel):
    variables: list[str]
    units: dict[str, str]
    window: dict[str, Any]
    method: str
    choices: list[ChoiceOut]
    coverage: dict[str, float] = Field(description="fraction of each variable's range over all plants that the "
                                                   "chosen plants span")


# ----------------------------------------------------------------- shared with the other growth routers


async def receive_table(request: Request) -> tuple[str, bytes, str]:
    """The uploaded table: ``(file name, bytes, SHA-256 of what was sent)``; one file, under the upload cap."""
    store, config = storage(request), settings(request)
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    key, folder = store.staging()
    try:
        received = await streaming.receive(request, folder, max_bytes=config.max_upload_bytes, max_files=1,
                                           default_name=TABLE_TYPES.get(content_type))
        if len(received.files) != 1:
            raise UploadRejected("send one table: a CSV or JSON body, or one multipart file", "one_file")
        file = received.files[0]
        return file.name, file.path.read_bytes(), received.sha256
    finally:
        store.delete_prefix(key)


async def import_plant_table(request: Request, access, db, parse, store, timezone: str | None):
    """A table of per-plant records (yields, manual measurements): received, every row checked (plants must
    be the project's), then stored whole, or refused with every bad row; an ``Idempotency-Key`` replays.

    ``parse(source, name)`` reads the records; ``store(db, project_id, records, name, count, user_id)``
    stores them and returns the upload row.
    """
    idem = idempotency(request, db, access.user.id)
    name, data, sha = await receive_table(request)

    def parse_and_store():
        if (replay := idem.replay(request_digest(request, f"sha256:{sha} timezone={timezone}"))) is not None:
            return replay
        codes = growth_store.plant_ids_by_code(db, access.project.id)
        try:
            records = growth_store.check_plants(lambda source: parse(source, name), data, codes, name)
        except UploadError as exc:
            raise rows_error(exc) from None
        upload = store(db, access.project.id, records, name, record_count(data, name), access.user.id)
        answer = created(201, GrowthUploadOut.model_validate(upload), idem)
        db.commit()
        return answer

    try:
        return await run_in_threadpool(parse_and_store)
    except BaseException:
        await run_in_threadpool(db.rollback)
        raise


def rows_error(exc: UploadError) -> ApiError:
    """The 422 of a refused table: every bad record as ``detail.problems`` ``[{row, reason}]``."""
    return ApiError(422, "invalid_rows", str(exc), detail=exc.as_dict())


def record_count(data: bytes, name: str) -> int:
    return len(load_records(data, name)[0])


def window(from_: datetime | None, to: datetime | None) -> tuple[datetime | None, datetime | None]:
    """The window's ends in UTC; a time outside the years uploads may hold is a 422, not an overflow."""
    ends = []
    for name, moment in (("from", from_), ("to", to)):
        if moment is None:
            ends.append(None)
            continue
        aware = moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)
        try:
            ends.append(growth_store.to_datetime(check_moment(aware)))
        except ValueError as exc:
            raise PhenoMVSError(f"{name}: {exc}") from None
    if ends[0] is not None and ends[1] is not None and ends[0] > ends[1]:
        raise PhenoMVSError("'from' is later than 'to'")
    return ends[0], ends[1]


def png_response(data: bytes, filename: str) -> Response:
    return Response(data, media_type="image/png", headers={"Content-Disposition": f'inline; filename="{filename}"'})


def environment_maps(db, project, layout: Layout, variables: list[str] | None, from_, to, options: dict):
    """The readings of the window and a map per variable (every variable of the readings by default)."""
    from phenomvs.growth.maps import environment_map

    readings = growth_store.load_readings(db, project.id, variables, *window(from_, to), layout=layout)
    missing = [v for v in variables or [] if v not in readings.units]
    if missing:
        raise PhenoMVSError(f"no readings of {', '.join(missing)}; the project has "
                            f"{', '.join(growth_store.stored_units(db, project.id)) or 'none'}")
    names = variables or readings.variables()
    return readings, [environment_map(readings, layout, v, **options) for v in names]


FromParam = Annotated[datetime | None, Query(alias="from", description="readings at or after (ISO 8601)")]
ToParam = Annotated[datetime | None, Query(description="readings at or before (ISO 8601)")]
MethodParam = Annotated[Literal["idw", "kriging", "universal"],
                        Query(description="idw, kriging (ordinary) or universal (kriging with a linear drift)")]
FormatParam = Annotated[Literal["json", "png"], Query(description="json or png")]


def map_options(method: str, statistic: str, resolution: float | None, power: float, neighbours: int | None,
                variogram: str) -> dict:
    return {"method": method, "statistic": statistic, "resolution": resolution, "power": power,
            "neighbours": neighbours, "variogram": variogram}


# ----------------------------------------------------------------- layout


@router.put("/layout", summary="Set the greenhouse layout (rows, spacing, orientation, landmarks)",
            response_model=LayoutModel, responses=responses(403))
def put_layout(body: LayoutModel, access: Member, db: DB):
    layout = Layout.from_dict(body.model_dump())  # the core's checks, beyond the types
    access.project.layout = layout.as_dict()
    db.commit()
    return LayoutModel.model_validate(access.project.layout)


@router.get("/layout", summary="The greenhouse layout", response_model=LayoutModel)
def get_layout(access: Viewer):
    if not access.project.layout:
        raise ApiError(404, "not_found", f"project {access.project.id} has no greenhouse layout yet: PUT one")
    return LayoutModel.model_validate(growth_store.project_layout(access.project).as_dict())


# ----------------------------------------------------------------- readings


@router.post("/environment/readings", status_code=201, response_model=GrowthUploadOut,
             summary="Upload sensor readings (CSV or JSON): all stored, or none with every bad record listed",
             description="Records: `timestamp` (ISO 8601 with an offset, or give `timezone`), a location (`row` + "
                         "`column` of the layout, `x` + `y` metres, or `plant`), optional `sensor`, and values "
                         "either wide (`temperature[°C]`, `humidity[%]`, `light[klx]` columns) or long "
                         "(`variable`, `value`, `unit`). Units convert to °C, %, lx ...; a bad upload answers 422 "
                         "with `detail.problems` = `[{row, reason}]` for every bad record and stores nothing.",
             openapi_extra=table_upload_spec("timestamp,sensor,row,column,temperature[°C],light[klx]\n"
                                             "2026-05-01T12:00:00Z,s1,1,1,24.5,31.2\n"),
             responses=responses(403, 413, 415))
async def upload_readings(request: Request, access: Member, db: DB,
                          timezone: Annotated[str | None, Query(max_length=64, description="zone of times without "
                                                                "an offset: +02:00 or Europe/Madrid")] = None):
    from phenomvs.growth import parse_readings

    idem = idempotency(request, db, access.user.id)
    name, data, sha = await receive_table(request)

    def parse_and_store():
        if (replay := idem.replay(request_digest(request, f"sha256:{sha} timezone={timezone}"))) is not None:
            return replay
        layout = growth_store.project_layout(access.project)
        try:
            readings = parse_readings(data, layout=layout, timezone=timezone, name=name)
        except UploadError as exc:
            raise rows_error(exc) from None
        upload = growth_store.store_readings(db, access.project.id, readings, layout, name,
                                             record_count(data, name), access.user.id)
        answer = created(201, GrowthUploadOut.model_validate(upload), idem,
                         f"/api/v1/projects/{access.project.id}/environment/uploads/{upload.id}")
        db.commit()
        return answer

    try:
        return await run_in_threadpool(parse_and_store)
    except BaseException:
        await run_in_threadpool(db.rollback)
        raise


@router.get("/environment/readings", summary="List sensor readings", response_model=Page[ReadingOut])
def list_readings(access: Viewer, db: DB, page: Paging,
                  variable: Annotated[str | None, Query(max_length=64)] = None,
                  sensor: Annotated[str | None, Query(max_length=120)] = None,
                  upload_id: Annotated[int | None, Query(description="only this upload's")] = None,
                  from_: FromParam = None, to: ToParam = None):
    statement = growth_store.readings_statement(access.project.id, [variable] if variable else None,
                                                *window(from_, to), sensor=sensor, upload_id=upload_id)
    rows, cursor = paginate(db, statement, EnvironmentReading.id, page)
    layout = growth_store.project_layout(access.project)
    return Page(items=[_reading_out(r, layout) for r in rows], next_cursor=cursor)


def _reading_out(reading: EnvironmentReading, layout: Layout | None) -> ReadingOut:
    """A stored reading with the x/y it has in the current layout (a reading located by row/column moves
    with the plants when the layout changes; the maps use the same places)."""
    x, y = growth_store.current_xy(reading, layout)
    return ReadingOut.model_validate(reading).model_copy(update={"x": x, "y": y})


@router.get("/environment/uploads", summary="List the imports of sensor readings", response_model=Page[GrowthUploadOut])
def list_uploads(access: Viewer, db: DB, page: Paging):
    statement = select(GrowthUpload).where(GrowthUpload.project_id == access.project.id,
                                           GrowthUpload.kind == "readings")
    rows, cursor = paginate(db, statement, GrowthUpload.id, page)
    return Page(items=[GrowthUploadOut.model_validate(r) for r in rows], next_cursor=cursor)


@router.get("/environment/uploads/{upload_id}", summary="Get an import of sensor readings",
            response_model=GrowthUploadOut)
def get_upload(upload_id: int, access: Viewer, db: DB):
    return GrowthUploadOut.model_validate(_readings_upload(db, upload_id, access.project.id))


@router.delete("/environment/uploads/{upload_id}", status_code=204, responses=responses(403),
               summary="Delete an import of sensor readings with all its readings")
def delete_upload(upload_id: int, access: Member, db: DB):
    delete_growth_upload(db, upload_id, access.project.id, "readings")
    return Response(status_code=204)


def find_upload(db, upload_id: int, project_id: int, kind: str) -> GrowthUpload:
    """The ``kind`` upload ``upload_id`` of the project, else 404 (another kind's id is not found here either)."""
    upload = db.get(GrowthUpload, upload_id)
    if upload is None or upload.project_id != project_id or upload.kind != kind:
        raise ApiError(404, "not_found", f"{kind} upload {upload_id} not found in project {project_id}")
    return upload


def delete_growth_upload(db, upload_id: int, project_id: int, kind: str) -> None:
    """Delete an upload and every row it stored, in one transaction."""
    from phenomvs.store.growth_models import ManualMeasurement, YieldRecord

    upload = find_upload(db, upload_id, project_id, kind)
    child = {"readings": EnvironmentReading, "yields": YieldRecord, "manual": ManualMeasurement}[kind]
    # A bulk delete of the children first: the ORM would load them one by one to cascade.
    db.execute(delete(child).where(child.upload_id == upload.id))
    db.delete(upload)
    db.commit()


def _readings_upload(db, upload_id: int, project_id: int) -> GrowthUpload:
    return find_upload(db, upload_id, project_id, "readings")


# ----------------------------------------------------------------- maps and selection


@router.get("/environment/map", response_model=MapOut, responses=PNG,
            summary="A variable interpolated over the greenhouse for a time window (JSON grid or PNG heat map)")
def get_environment_map(access: Viewer, db: DB,
                    variable: Annotated[str, Query(max_length=64, description="e.g. light, temperature, humidity")],
                    from_: FromParam = None, to: ToParam = None, method: MethodParam = "idw",
                    statistic: Annotated[Literal["mean", "median", "min", "max"],
                                         Query(description="one value per sensor over the window")] = "mean",
                    resolution: Annotated[float | None, Query(gt=0, description="grid step, metres")] = None,
                    power: Annotated[float, Query(gt=0, le=10, description="IDW power")] = 2.0,
                    neighbours: Annotated[int | None, Query(ge=1, description="IDW: nearest sensors used")] = None,
                    variogram: Annotated[Literal["exponential", "spherical", "gaussian"],
                                         Query(description="kriging variogram")] = "exponential",
                    highlight: Annotated[str | None, Query(max_length=2000, description="plant codes to ring on "
                                                           "the PNG, e.g. 1-1,3-4")] = None,
                    format: FormatParam = "json"):
    from phenomvs.growth.maps import map_png

    layout = growth_store.require_layout(access.project)
    _, (env,) = environment_maps(db, access.project, layout, [variable], from_, to,
                                 map_options(method, statistic, resolution, power, neighbours, variogram))
    if format == "png":
        codes = _codes(highlight, layout)
        return png_response(map_png(env, layout, highlight=codes or None), f"{variable}-map.png")
    return JSONResponse(to_jsonable(env.as_dict(), digits=12))


@router.get("/environment/selection", response_model=SelectionOut, responses=PNG,
            summary="Propose k plants that span the environmental range, with the reason for each")
def get_environment_selection(access: Viewer, db: DB,
                          k: Annotated[int, Query(ge=1, le=1000, description="plants to choose (the paper: 8)")] = 8,
                          variables: Annotated[str | None, Query(max_length=500, description="comma-separated; "
                                                                 "default every variable of the readings")] = None,
                          exclude: Annotated[str | None, Query(max_length=10_000, description="plant codes not to "
                                                               "choose, e.g. border plants 1-1,1-12")] = None,
                          decorrelate: Annotated[bool, Query(description="Mahalanobis distance: variables with one "
                                                             "cause count once")] = False,
                          from_: FromParam = None, to: ToParam = None, method: MethodParam = "idw",
                          format: FormatParam = "json"):
    from phenomvs.growth.maps import map_png, plant_environment
    from phenomvs.growth.selection import coverage, select_plants

    layout = growth_store.require_layout(access.project)
    names = _variables(variables)
    readings, maps = environment_maps(db, access.project, layout, names, from_, to,
                                      map_options(method, "mean", None, 2.0, None, "exponential"))
    names = [m.variable for m in maps]
    environment = plant_environment(maps)
    choices = select_plants(environment, k, variables=names, units=readings.units,
                            exclude=_codes(exclude, layout), decorrelate=decorrelate)
    chosen = [c.code for c in choices]
    if format == "png":
        return png_response(map_png(maps[0], layout, highlight=chosen,
                                    title=f"{maps[0].variable} and the {len(chosen)} plants chosen"),
                            "selection.png")
    ids = growth_store.plant_ids_by_code(db, access.project.id)
    out = {"variables": names, "units": {v: readings.units[v] for v in names}, "window": maps[0].as_dict()["window"],
           "method": method, "choices": [{**c.as_dict(), "plant_id": ids.get(c.code)} for c in choices],
           "coverage": coverage(environment, chosen, names)}
    return JSONResponse(to_jsonable(out, digits=12))


def _variables(text: str | None) -> list[str] | None:
    """Variable names of a comma-separated query, each once in the order given (``light,light`` would count
    light twice in every distance); None when none is asked for (every variable of the readings)."""
    if text is None:
        return None
    names = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    if not names:
        raise PhenoMVSError(f"variables names no variable: {text!r} (e.g. light,temperature)")
    return names


def _codes(text: str | None, layout: Layout) -> list[str]:
    codes = [plant_code(*parse_code(c)) for c in text.split(",") if c.strip()] if text else []
    for code in codes:
        layout.position(code)  # outside the layout: a clear 422
    return codes
