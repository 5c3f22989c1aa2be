"""The growth-and-climate endpoints on SQLite and Postgres: layout, sensor readings (all or nothing), maps and
the choice of plants, growth series and curves, group comparison and yields, validation against manual
measurements and against a reference cloud, and who may do what.

Every number is checked against :mod:`phenomvs.growth` called directly on the same inputs, or against a
known truth (a logistic curve's parameters, a known rigid transform).
"""

from __future__ import annotations

import csv
import io
import json
from datetime import datetime, timezone

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import func, inspect, select

from phenomvs.growth import parse_observations, parse_readings, parse_yield
from phenomvs.growth import synth_climate as sc
from phenomvs.growth.compare import compare
from phenomvs.growth.curves import fit_growth, growth_rates, logistic
from phenomvs.growth.layout import Layout, parse_code
from phenomvs.growth.maps import environment_map, plant_environment
from phenomvs.growth.observations import OBSERVABLE
from phenomvs.growth.selection import select_plants
from phenomvs.growth.tables import iso_time
from phenomvs.growth.validate import validate_cloud, validation_report
from phenomvs.store import growth_models, migrate
from phenomvs.store.db import make_engine, transaction
from phenomvs.store.growth_models import EnvironmentReading, GrowthUpload, ManualMeasurement, YieldRecord
from phenomvs.store.models import Artifact, Base, Capture, CaptureSource, Observation, Plant
from phenomvs.store.storage import LocalStorage
from phenomvs_api.growth_schemas import CompareOut

API = "/api/v1"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DAY = 86400.0
LAYOUT = sc.greenhouse_layout(4, 6)


@pytest.fixture
def app(settings):
    """A1's app, with the growth routers included when ``create_app`` does not include them yet."""
    from phenomvs_api.app import API_PREFIX, create_app
    from phenomvs_api.routers import environment, growth, validation

    app = create_app(settings)
    if f"{API_PREFIX}/projects/{{project_id}}/environment/readings" not in app.openapi()["paths"]:
        for module in (environment, growth, validation):
            app.include_router(module.router, prefix=API_PREFIX)
    app.openapi_schema = None  # described again with the routes just added
    return app


@pytest.fixture
def world(client, accounts):
    """A project with the synthetic layout, its admin, a member and a viewer; and a second project."""
    admin = accounts.user()
    pid = client.post(f"{API}/projects", json={"name": "greenhouse"}, headers=admin.headers).json()["id"]
    other_admin = accounts.user()
    other = client.post(f"{API}/projects", json={"name": "other"}, headers=other_admin.headers).json()["id"]
    put = client.put(f"{API}/projects/{pid}/layout", json=LAYOUT.as_dict(), headers=admin.headers)
    assert put.status_code == 200, put.text
    return {"pid": pid, "admin": admin, "member": accounts.user(project_id=pid, role="member"),
            "viewer": accounts.user(project_id=pid, role="viewer"), "other": other, "outsider": other_admin}


def _csv(records: list[dict]) -> bytes:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(records[0]))
    writer.writeheader()
    writer.writerows(records)
    return buffer.getvalue().encode()


def _readings_csv(days: float = 1.0, step_hours: float = 2.0, seed: int = 0) -> bytes:
    return _csv(sc.sensor_readings(LAYOUT, days=days, step_hours=step_hours, seed=seed))


def _post_table(client, url: str, data: bytes, headers: dict, content_type: str = "text/csv", **params):
    return client.post(url, content=data, headers={**headers, "Content-Type": content_type}, params=params)


def _count(sessions, model, **where) -> int:
    with sessions() as session:
        statement = select(func.count()).select_from(model)
        for name, value in where.items():
            statement = statement.where(getattr(model, name) == value)
        return session.scalar(statement)


def _insert_observations(sessions, project_id: int, records: list[dict]) -> dict[str, int]:
    """Plants (by code), one capture per plant and time, and an Observation row per record (SI values)."""
    parsed = parse_observations(records)
    ids: dict[str, int] = {}
    captures: dict[tuple, int] = {}
    with transaction(sessions) as session:
        for code in parsed.plants():
            plant = session.scalar(select(Plant).where(Plant.project_id == project_id, Plant.code == code))
            if plant is None:
                row, column = parse_code(code)
                plant = Plant(project_id=project_id, code=code, row=row, column=column)
                session.add(plant)
                session.flush()
            ids[code] = plant.id
        for code, t, trait, value in zip(parsed.plant, parsed.time, parsed.trait, parsed.value):
            when = datetime.fromtimestamp(t, tz=timezone.utc)
            if (code, t) not in captures:
                capture = Capture(project_id=project_id, plant_id=ids[code], captured_at=when,
                                  source=CaptureSource.cloud)
                session.add(capture)
                session.flush()
                captures[(code, t)] = capture.id
            session.add(Observation(project_id=project_id, plant_id=ids[code], capture_id=captures[(code, t)],
                                    captured_at=when, trait=trait, element=0, value=float(value),
                                    unit=OBSERVABLE[trait]))
    return ids


# ----------------------------------------------------------------- schema


def test_growth_migration_up_down_and_schema_matches_models(db_url):
    """0002 creates exactly the growth tables of the models; down to 0001 removes them and only them."""
    engine = make_engine(db_url)
    try:
        growth_tables = {t for t in Base.metadata.tables if t in {m.__tablename__ for m in (
            growth_models.GrowthUpload, growth_models.EnvironmentReading, growth_models.YieldRecord,
            growth_models.ManualMeasurement, growth_models.ReferenceValidation)}}
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True,
                                                                   "compare_server_default": True})
            assert compare_metadata(context, Base.metadata) == []
        engine.dispose()
        migrate.downgrade(db_url, "0001")
        tables = set(inspect(engine).get_table_names())
        assert tables & growth_tables == set() and "observations" in tables
        engine.dispose()
    finally:
        migrate.upgrade(db_url)
        engine.dispose()
    assert growth_tables <= set(inspect(engine).get_table_names())
    engine.dispose()


# ----------------------------------------------------------------- layout


def test_layout_round_trip_and_validation(client, world):
    pid, h = world["pid"], world["admin"].headers
    got = client.get(f"{API}/projects/{pid}/layout", headers=world["viewer"].headers)
    assert got.status_code == 200
    assert got.json()["rows"] == 4 and got.json()["columns"] == 6
    assert got.json()["landmarks"] == LAYOUT.as_dict()["landmarks"]
    # The project row holds it too (A1's project route reads the same column).
    assert client.get(f"{API}/projects/{pid}", headers=h).json()["layout"]["row_spacing"] == LAYOUT.row_spacing

    bad = [{**LAYOUT.as_dict(), "rows": 0}, {**LAYOUT.as_dict(), "plant_spacing": -1},
           {**LAYOUT.as_dict(), "landmarks": [{"name": "fan", "points": [[1, 2, 3]]}]},
           {**LAYOUT.as_dict(), "colour": "green"}, {"rows": 3}]
    for body in bad:
        answer = client.put(f"{API}/projects/{pid}/layout", json=body, headers=h)
        assert answer.status_code == 422, body
        assert set(answer.json()["error"]) == {"code", "message", "detail"}
    assert client.get(f"{API}/projects/{pid}/layout", headers=h).json()["rows"] == 4  # unchanged

    changed = {**LAYOUT.as_dict(), "orientation_deg": 90.0, "name": "house 2"}
    assert client.put(f"{API}/projects/{pid}/layout", json=changed, headers=world["member"].headers).status_code == 200
    assert client.get(f"{API}/projects/{pid}/layout", headers=h).json()["orientation_deg"] == 90.0
    assert client.put(f"{API}/projects/{pid}/layout", json=changed,
                      headers=world["viewer"].headers).status_code == 403
    assert client.get(f"{API}/projects/{world['other']}/layout", headers=h).status_code == 404
    assert client.get(f"{API}/projects/{world['other']}/layout",
                      headers=world["outsider"].headers).json()["error"]["code"] == "not_found"  # none set


# ----------------------------------------------------------------- readings


def test_readings_upload_list_and_delete(client, world, sessions):
    pid, h = world["pid"], world["member"].headers
    data = _readings_csv()
    expected = parse_readings(data, layout=LAYOUT, name="r.csv")
    answer = _post_table(client, f"{API}/projects/{pid}/environment/readings", data,
                         {**h, "Idempotency-Key": "readings-1"})
    assert answer.status_code == 201, answer.text
    upload = answer.json()
    assert upload["kind"] == "readings" and upload["rows"] == len(expected)
    assert upload["records"] == len(data.decode().splitlines()) - 1
    assert upload["summary"]["variables"]["light"]["unit"] == "lx"
    # A retry with the same key is the same upload, stored once.
    again = _post_table(client, f"{API}/projects/{pid}/environment/readings", data,
                        {**h, "Idempotency-Key": "readings-1"})
    assert again.status_code == 201 and again.json()["id"] == upload["id"]
    assert again.headers.get("Idempotent-Replayed") == "true"
    assert _count(sessions, EnvironmentReading) == len(expected)

    # Paginated list with filters; row/column are the layout's (the upload gave rows and columns).
    first = client.get(f"{API}/projects/{pid}/environment/readings", params={"variable": "temperature",
                                                                            "limit": 10}, headers=h).json()
    assert len(first["items"]) == 10 and first["next_cursor"]
    assert all(r["variable"] == "temperature" and r["unit"] == "°C" for r in first["items"])
    seen, cursor = len(first["items"]), first["next_cursor"]
    while cursor:
        page = client.get(f"{API}/projects/{pid}/environment/readings",
                          params={"variable": "temperature", "limit": 50, "cursor": cursor}, headers=h).json()
        seen, cursor = seen + len(page["items"]), page["next_cursor"]
    assert seen == int(np.sum(expected.variable == "temperature"))
    one = first["items"][0]
    source = next(r for r in sc.sensor_readings(LAYOUT, days=1, step_hours=2) if r["sensor"] == one["sensor"])
    assert one["row"] == pytest.approx(float(source["row"])) and one["column"] == pytest.approx(float(source["column"]))
    assert one["x"] == pytest.approx(LAYOUT.position_rc(float(source["row"]), float(source["column"]))[0])
    window = client.get(f"{API}/projects/{pid}/environment/readings", headers=h, params={
        "variable": "light", "from": iso_time(expected.time.min() + 3600), "to": iso_time(expected.time.max()),
        "limit": 1000}).json()
    assert len(window["items"]) == int(np.sum((expected.variable == "light") & (expected.time >= expected.time.min()
                                                                                 + 3600)))

    # JSON (long form) and a multipart file are uploads too.
    records = expected.to_records()[:30]
    as_json = _post_table(client, f"{API}/projects/{pid}/environment/readings",
                          json.dumps({"readings": records}).encode(), h, "application/json")
    assert as_json.status_code == 201 and as_json.json()["rows"] == 30, as_json.text
    as_file = client.post(f"{API}/projects/{pid}/environment/readings", headers=h,
                          files=[("file", ("week.csv", data, "text/csv"))])
    assert as_file.status_code == 201 and as_file.json()["name"] == "week.csv"
    listed = client.get(f"{API}/projects/{pid}/environment/uploads", headers=world["viewer"].headers).json()["items"]
    assert [u["id"] for u in listed] == [upload["id"], as_json.json()["id"], as_file.json()["id"]]

    # Deleting an upload removes its readings and nothing else.
    assert client.delete(f"{API}/projects/{pid}/environment/uploads/{as_file.json()['id']}",
                         headers=world["viewer"].headers).status_code == 403
    assert client.delete(f"{API}/projects/{pid}/environment/uploads/{as_file.json()['id']}",
                         headers=h).status_code == 204
    assert _count(sessions, EnvironmentReading) == len(expected) + 30
    assert _count(sessions, EnvironmentReading, upload_id=as_file.json()["id"]) == 0
    assert client.get(f"{API}/projects/{pid}/environment/uploads/{as_file.json()['id']}",
                      headers=h).status_code == 404
    # Another project's upload is not found through this project, and its readings are not listed here.
    theirs = _post_table(client, f"{API}/projects/{world['other']}/environment/readings",
                         json.dumps(records).encode(), world["outsider"].headers, "application/json").json()["id"]
    admin = world["admin"].headers
    assert client.get(f"{API}/projects/{pid}/environment/uploads/{theirs}", headers=admin).status_code == 404
    assert client.delete(f"{API}/projects/{pid}/environment/uploads/{theirs}", headers=admin).status_code == 404
    assert client.get(f"{API}/projects/{pid}/environment/readings", params={"upload_id": theirs},
                      headers=admin).json()["items"] == []
    assert _count(sessions, EnvironmentReading, upload_id=theirs) == 30
    # That project has no layout: x/y are kept, row/column stay empty, and a map needs the layout first.
    listed_there = client.get(f"{API}/projects/{world['other']}/environment/readings",
                              headers=world["outsider"].headers).json()["items"]
    assert listed_there[0]["row"] is None and listed_there[0]["x"] == pytest.approx(records[0]["x"])
    no_layout = client.get(f"{API}/projects/{world['other']}/environment/map", params={"variable": "light"},
                           headers=world["outsider"].headers)
    assert no_layout.status_code == 422 and "layout" in no_layout.json()["error"]["message"]


def test_bad_readings_are_refused_whole_with_every_bad_row(client, world, sessions):
    pid, h = world["pid"], world["member"].headers
    good = sc.sensor_readings(LAYOUT, days=0.25, step_hours=1)
    lines = _csv(good).decode().splitlines()
    header = lines[0].split(",")
    bad_rows = {3: ("timestamp", "yesterday"), 7: ("row", "99"), 11: ("humidity[%]", "wet")}
    for line_number, (column, value) in bad_rows.items():
        cells = lines[line_number - 1].split(",")
        cells[header.index(column)] = value
        lines[line_number - 1] = ",".join(cells)
    answer = _post_table(client, f"{API}/projects/{pid}/environment/readings", ("\n".join(lines) + "\n").encode(), h)
    assert answer.status_code == 422
    error = answer.json()["error"]
    assert error["code"] == "invalid_rows" and "nothing imported" in error["message"]
    problems = error["detail"]["problems"]
    assert [p["row"] for p in problems] == sorted(bad_rows)
    assert "ISO 8601" in problems[0]["reason"] and "outside the layout" in problems[1]["reason"]
    assert "humidity" in problems[2]["reason"]
    assert _count(sessions, EnvironmentReading) == 0 and _count(sessions, GrowthUpload) == 0

    # A unit that clashes with the stored one is refused whole as well.
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", _csv(good), h).status_code == 201
    par = [{"timestamp": "2024-03-01T12:00:00Z", "x": 1.0, "y": 1.0, "variable": "light", "value": 400,
            "unit": "µmol m⁻² s⁻¹"}]
    clash = _post_table(client, f"{API}/projects/{pid}/environment/readings", json.dumps(par).encode(), h,
                        "application/json")
    assert clash.status_code == 422 and "one unit per variable" in clash.json()["error"]["message"], clash.text
    assert _count(sessions, GrowthUpload) == 1


# ----------------------------------------------------------------- maps and selection


def test_map_equals_the_core_on_the_same_readings(client, world):
    pid, h = world["pid"], world["viewer"].headers
    data = _readings_csv()
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", data,
                       world["member"].headers).status_code == 201
    readings = parse_readings(data, layout=LAYOUT, name="r.csv")
    for method in ("idw", "kriging"):
        got = client.get(f"{API}/projects/{pid}/environment/map", params={"variable": "light", "method": method},
                         headers=h)
        assert got.status_code == 200, got.text
        body = got.json()
        core = environment_map(readings, LAYOUT, "light", method=method)
        assert body["unit"] == "lx" and body["method"] == method
        np.testing.assert_allclose(np.array(body["grid"]), core.grid, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(body["x"], core.x, rtol=1e-9)
        assert body["plants"].keys() == core.plants.keys()
        np.testing.assert_allclose([body["plants"][c] for c in core.plants], list(core.plants.values()), rtol=1e-9)
        assert len(body["sensors"]) == 12
    # A window: the map of the afternoon only.
    start, end = readings.time.min() + 12 * 3600, readings.time.min() + 18 * 3600
    windowed = client.get(f"{API}/projects/{pid}/environment/map", headers=h, params={
        "variable": "temperature", "from": iso_time(start), "to": iso_time(end)}).json()
    core = environment_map(readings, LAYOUT, "temperature", start=start, end=end)
    np.testing.assert_allclose(np.array(windowed["grid"]), core.grid, rtol=1e-9)
    assert windowed["window"]["start"] == iso_time(start)

    png = client.get(f"{API}/projects/{pid}/environment/map", params={"variable": "light", "format": "png",
                                                                      "highlight": "1-1,4-6"}, headers=h)
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content.startswith(PNG_MAGIC) and len(png.content) > 5000
    unknown = client.get(f"{API}/projects/{pid}/environment/map", params={"variable": "co2"}, headers=h)
    assert unknown.status_code == 422 and "co2" in unknown.json()["error"]["message"]
    empty = client.get(f"{API}/projects/{pid}/environment/map", headers=h, params={
        "variable": "light", "from": "2030-01-01T00:00:00Z"})
    assert empty.status_code == 422


def test_selection_returns_k_plants_with_reasons(client, world, sessions):
    pid, h = world["pid"], world["viewer"].headers
    data = _readings_csv()
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", data,
                       world["member"].headers).status_code == 201
    plant = client.post(f"{API}/projects/{pid}/plants", json={"code": "1-1", "row": 1, "column": 1},
                        headers=world["member"].headers).json()
    got = client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 4}, headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    readings = parse_readings(data, layout=LAYOUT, name="r.csv")
    environment = plant_environment([environment_map(readings, LAYOUT, v) for v in readings.variables()])
    core = select_plants(environment, 4, variables=readings.variables(), units=readings.units)
    assert [c["code"] for c in body["choices"]] == [c.code for c in core]
    assert len({c["code"] for c in body["choices"]}) == 4
    assert all(c["reason"] and c["reason"] == k.reason for c, k in zip(body["choices"], core))
    assert body["variables"] == readings.variables() and set(body["coverage"]) == set(readings.variables())
    ids = {c["code"]: c["plant_id"] for c in body["choices"]}
    assert all(v == (plant["id"] if code == "1-1" else None) for code, v in ids.items())
    chosen = [c["code"] for c in body["choices"]]
    excluded = client.get(f"{API}/projects/{pid}/environment/selection", headers=h,
                          params={"k": 3, "variables": "light", "exclude": chosen[0]}).json()
    assert len(excluded["choices"]) == 3 and chosen[0] not in [c["code"] for c in excluded["choices"]]
    assert excluded["variables"] == ["light"]
    png = client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 4, "format": "png"}, headers=h)
    assert png.status_code == 200 and png.content.startswith(PNG_MAGIC)
    assert client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 999},
                      headers=h).status_code == 422


# ----------------------------------------------------------------- growth


def test_growth_series_and_fit_of_a_plant(client, world, sessions):
    pid, h = world["pid"], world["viewer"].headers
    K, r, t0 = 1.2, 0.12, 24.0  # m, 1/day, day
    days = np.arange(0.0, 49.0, 7.0)
    rng = np.random.default_rng(3)
    heights = logistic(days, K, r, t0) * (1 + 0.003 * rng.standard_normal(len(days)))
    start = 1714550400.0  # 2024-05-01T08:00:00Z
    records = [{"plant": "2-3", "captured_at": iso_time(start + d * DAY), "trait": "plant_height", "value": v,
                "unit": "m"} for d, v in zip(days, heights)]
    records += [{"plant": "2-4", "captured_at": iso_time(start + d * DAY), "trait": "plant_height", "value": 0.5,
                 "unit": "m"} for d in days[:3]]
    ids = _insert_observations(sessions, pid, records)
    got = client.get(f"{API}/projects/{pid}/growth/plants/{ids['2-3']}", params={"trait": "plant_height"}, headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    assert body["plant_code"] == "2-3" and body["unit"] == "m" and body["origin"] == iso_time(start)
    np.testing.assert_allclose(body["days"], days, atol=1e-9)
    np.testing.assert_allclose(body["values"], heights, rtol=1e-9)
    np.testing.assert_allclose(body["rates"]["absolute"], growth_rates(days, heights)["absolute"], rtol=1e-9)
    core = fit_growth(days, heights)
    fit = body["fit"]
    assert fit["best"] == core.best
    logistic_fit = fit["fits"]["logistic"]
    for name, true in (("K", K), ("r", r), ("t0", t0)):
        assert logistic_fit["params"][name] == pytest.approx(core.fits["logistic"].params[name], rel=1e-6)
        assert logistic_fit["params"][name] == pytest.approx(true, rel=0.05)  # the truth, within the noise
    # Three captures: no curve, and the reason.
    short = client.get(f"{API}/projects/{pid}/growth/plants/{ids['2-4']}", headers=h).json()
    assert short["fit"]["best"] is None and "captures" in short["fit"]["reason"]
    png = client.get(f"{API}/projects/{pid}/growth/plants/{ids['2-3']}", params={"format": "png"}, headers=h)
    assert png.status_code == 200 and png.content.startswith(PNG_MAGIC)
    none = client.get(f"{API}/projects/{pid}/growth/plants/{ids['2-3']}", params={"trait": "stem_length"}, headers=h)
    assert none.status_code == 422 and "no observations of stem_length" in none.json()["error"]["message"]
    assert client.get(f"{API}/projects/{pid}/growth/plants/{ids['2-3']}", params={"trait": "colour"},
                      headers=h).status_code == 422


def test_compare_and_yields(client, world, sessions):
    pid, member, h = world["pid"], world["member"].headers, world["viewer"].headers
    codes = ["1-1", "1-6", "2-2", "3-5", "4-1", "4-6"]
    observations = sc.cohort_observations(LAYOUT, codes, captures=5, seed=4)
    _insert_observations(sessions, pid, observations)
    data = _readings_csv()
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", data, member).status_code == 201
    yields = _csv(sc.yield_records(LAYOUT, codes, seed=5))
    bad = yields.decode().replace("\n4-1,", "\n9-9,", 1).encode()
    refused = _post_table(client, f"{API}/projects/{pid}/yields", bad, member)
    assert refused.status_code == 422
    problems = refused.json()["error"]["detail"]["problems"]
    assert len(problems) == 1 and "9-9" in problems[0]["reason"] and problems[0]["row"] == 1 + codes.index("4-1") + 1
    assert _count(sessions, YieldRecord) == 0
    assert _post_table(client, f"{API}/projects/{pid}/yields", yields, h).status_code == 403
    stored = _post_table(client, f"{API}/projects/{pid}/yields", yields, member)
    assert stored.status_code == 201 and stored.json()["rows"] == len(codes), stored.text
    listed = client.get(f"{API}/projects/{pid}/yields", headers=h).json()["items"]
    core_yields = parse_yield(yields, name="y.csv")
    assert sorted(y["fruit_count"] for y in listed) == sorted(core_yields.total("fruit_count").values())
    assert sum(y["fruit_weight"] for y in listed) == pytest.approx(sum(core_yields.total("fruit_weight").values()))

    got = client.get(f"{API}/projects/{pid}/growth/compare", params={"trait": "plant_height", "variable": "light"},
                     headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    readings = parse_readings(data, layout=LAYOUT, name="r.csv")
    environment = plant_environment([environment_map(readings, LAYOUT, v) for v in readings.variables()])
    core = compare(parse_observations(observations), environment, "light", "plant_height", yields=core_yields)
    assert body["groups"]["high"] == core["groups"]["high"] and body["groups"]["low"] == core["groups"]["low"]
    assert body["final"]["statistic"] == pytest.approx(core["final"]["statistic"], rel=1e-6)
    assert body["final"]["p"] == pytest.approx(core["final"]["p"], rel=1e-6)
    np.testing.assert_allclose(body["curves"]["difference"], core["curves"]["difference"], rtol=1e-6)
    assert body["correlations"]["final"]["light"]["pearson_r"] == pytest.approx(
        core["correlations"]["final"]["light"]["pearson_r"], rel=1e-6)
    assert body["yield"]["fruit_count"]["test"]["statistic"] == pytest.approx(
        core["yield"]["fruit_count"]["test"]["statistic"], rel=1e-6)
    assert body["units"]["light"] == "lx"
    # Brighter plants grow taller in the synthetic greenhouse: the high-light group's final height is larger.
    assert body["final"]["mean_high"] > body["final"]["mean_low"]

    threshold = float(np.median(list(core["environment"][c]["light"] for c in codes)))
    by_threshold = client.get(f"{API}/projects/{pid}/growth/compare", headers=h, params={
        "variable": "light", "split": "threshold", "threshold": threshold, "test": "mannwhitney"}).json()
    assert by_threshold["groups"]["rule"] == "threshold"
    assert client.get(f"{API}/projects/{pid}/growth/compare", params={"variable": "light", "split": "threshold"},
                      headers=h).status_code == 422
    png = client.get(f"{API}/projects/{pid}/growth/compare", params={"variable": "light", "format": "png"}, headers=h)
    assert png.status_code == 200 and png.content.startswith(PNG_MAGIC)
    # An import of yields is deleted whole (not through the readings route); a re-upload restores it.
    assert client.delete(f"{API}/projects/{pid}/environment/uploads/{stored.json()['id']}",
                         headers=member).status_code == 404
    assert client.delete(f"{API}/projects/{pid}/yields/uploads/{stored.json()['id']}", headers=member).status_code == 204
    assert _count(sessions, YieldRecord) == 0
    assert _post_table(client, f"{API}/projects/{pid}/yields", yields, member).status_code == 201
    listed = client.get(f"{API}/projects/{pid}/yields", headers=h).json()["items"]
    # A deleted plant takes its yield records with it.
    gone = next(y["plant_id"] for y in listed)
    assert client.delete(f"{API}/projects/{pid}/plants/{gone}", headers=member).status_code == 204
    assert _count(sessions, YieldRecord) == len(codes) - 1


# ----------------------------------------------------------------- validation


def test_manual_validation_report_equals_the_core(client, world, sessions):
    pid, member, h = world["pid"], world["member"].headers, world["viewer"].headers
    codes = ["1-2", "2-5", "3-3", "4-4"]
    computed = sc.cohort_observations(LAYOUT, codes, captures=4, seed=6)
    _insert_observations(sessions, pid, computed)
    manual = _csv(sc.manual_measurements(LAYOUT, codes, captures=4, seed=7))
    lines = manual.decode().splitlines()
    lines[2] = lines[2].replace("plant_height", "plant_colour").replace("stem_length", "plant_colour")
    lines[4] = "7-7" + lines[4][lines[4].index(","):]
    refused = _post_table(client, f"{API}/projects/{pid}/validation/manual", ("\n".join(lines) + "\n").encode(), member)
    assert refused.status_code == 422
    assert [p["row"] for p in refused.json()["error"]["detail"]["problems"]] == [3, 5]
    assert _count(sessions, ManualMeasurement) == 0 and _count(sessions, GrowthUpload) == 0
    assert _post_table(client, f"{API}/projects/{pid}/validation/manual", manual, h).status_code == 403
    stored = _post_table(client, f"{API}/projects/{pid}/validation/manual", manual, member)
    assert stored.status_code == 201, stored.text

    got = client.get(f"{API}/projects/{pid}/validation/manual/report", headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    core = validation_report(parse_observations(manual, name="m.csv"), parse_observations(computed))
    assert set(body["traits"]) == set(core["traits"]) == {"plant_height", "stem_length"}
    for trait, stats in core["traits"].items():
        for key in ("r2", "mape", "mae", "rmse", "n"):
            assert body["traits"][trait][key] == pytest.approx(stats[key], rel=1e-6), (trait, key)
        assert body["traits"][trait]["bland_altman"]["bias"] == pytest.approx(stats["bland_altman"]["bias"],
                                                                              rel=1e-6, abs=1e-12)
    assert len(body["pairs"]) == len(core["pairs"]) and body["unmatched"] == []
    one = client.get(f"{API}/projects/{pid}/validation/manual/report", params={"trait": "stem_length"},
                     headers=h).json()
    assert set(one["traits"]) == {"stem_length"}
    png = client.get(f"{API}/projects/{pid}/validation/manual/report", params={"format": "png"}, headers=h)
    assert png.status_code == 200 and png.content.startswith(PNG_MAGIC)
    assert client.delete(f"{API}/projects/{pid}/validation/manual/uploads/{stored.json()['id']}",
                         headers=h).status_code == 403
    assert client.delete(f"{API}/projects/{pid}/validation/manual/uploads/{stored.json()['id']}",
                         headers=member).status_code == 204
    assert _count(sessions, ManualMeasurement) == 0
    assert client.get(f"{API}/projects/{pid}/validation/manual/report", headers=h).status_code == 422


def _ply(points: np.ndarray) -> bytes:
    header = (f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n")
    return (header + "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in points)).encode()


def test_reference_cloud_report_recovers_a_known_motion(client, world, sessions, settings):
    from phenomvs.synth import make_twin

    pid, member, h = world["pid"], world["member"].headers, world["viewer"].headers
    plant = client.post(f"{API}/projects/{pid}/plants", json={"code": "2-2"}, headers=member).json()["id"]
    capture = client.post(f"{API}/projects/{pid}/captures", headers=member, json={
        "plant_id": plant, "captured_at": "2026-05-01T09:00:00Z", "source": "cloud"}).json()["id"]
    reference = make_twin(4, 11, n_points=1500).cloud.points
    angle = np.radians(40.0)
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = reference @ rotation.T + [0.3, -0.2, 0.05]  # the capture's cloud, in another frame

    url = f"{API}/projects/{pid}/captures/{capture}/reference"
    assert client.get(f"{url}/report", headers=h).status_code == 409  # no reference yet
    assert client.post(url, headers=h, files=[("file", ("scan.ply", _ply(reference)))]).status_code == 403
    assert client.post(url, headers=member, files=[("file", ("scan.png", PNG_MAGIC + b"x" * 40))]).status_code == 415
    assert client.post(url, headers=member, files=[("file", ("scan.ply", _ply(reference)[:-200]))]).status_code == 422
    uploaded = client.post(url, headers=member, files=[("file", ("scan.ply", _ply(reference)))])
    assert uploaded.status_code == 201, uploaded.text
    assert uploaded.json()["kind"] == "reference" and uploaded.json()["name"] == "reference/scan.ply"
    assert client.post(url, headers=member, files=[("file", ("scan.ply", _ply(reference)))]).status_code == 409
    assert client.get(f"{url}/report", headers=h).status_code == 409  # no plant cloud yet

    storage = LocalStorage(settings.storage_dir)
    key = f"projects/{pid}/captures/{capture}/jobs/1/traits/plant.ply"
    stored = storage.put_stream(key, [_ply(moved)])
    with transaction(sessions) as session:
        session.add(Artifact(project_id=pid, capture_id=capture, job_id=None, stage="traits", kind="plant_cloud",
                             name="plant.ply", path=key, media_type="application/octet-stream", size=stored.size,
                             sha256=stored.sha256))
    got = client.get(f"{url}/report", headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    metrics = body["metrics"]
    assert body["cached"] is False and body["reference"]["id"] == uploaded.json()["id"]
    assert metrics["hausdorff"] < 0.002 and metrics["chamfer"] < 0.0005  # ASCII PLY keeps 1 µm
    assert metrics["f_score"]["5mm"] > 0.99 and metrics["f_score"]["10mm"] >= metrics["f_score"]["5mm"]
    recovered = np.array(metrics["registration"]["transform"])
    np.testing.assert_allclose(recovered[:3, :3], rotation.T, atol=2e-3)  # capture -> reference undoes the motion
    core = validate_cloud(reference, moved)
    assert metrics["hausdorff"] == pytest.approx(core["hausdorff"], abs=5e-4)
    cached = client.get(f"{url}/report", headers=h).json()
    assert cached["cached"] is True and cached["metrics"] == metrics
    assert client.get(f"{url}/report", params={"refresh": True}, headers=h).json()["cached"] is False
    assert client.get(f"{API}/projects/{world['other']}/captures/{capture}/reference/report",
                      headers=world["outsider"].headers).status_code == 404


# ----------------------------------------------------------------- bad times, yields, layout changes and caps


def test_times_outside_the_years_held_are_bad_rows_not_errors(client, world, sessions):
    """Year 1 at +05:00 and year 9999 at -12:00 are valid ISO 8601 but no UTC datetime: 422 naming the row."""
    pid, h = world["pid"], world["member"].headers
    for moment in ("0001-01-01T00:00:00+05:00", "9999-12-31T23:59:59-12:00"):
        body = f"timestamp,x,y,light[lx]\n2024-03-01T12:00:00Z,1,1,4\n{moment},1,1,4\n".encode()
        answer = _post_table(client, f"{API}/projects/{pid}/environment/readings", body, h)
        assert answer.status_code == 422, answer.text
        problems = answer.json()["error"]["detail"]["problems"]
        assert [p["row"] for p in problems] == [3] and "outside the years 1900 to 2199" in problems[0]["reason"]
    client.post(f"{API}/projects/{pid}/plants", json={"code": "1-1"}, headers=h)
    manual = _post_table(client, f"{API}/projects/{pid}/validation/manual",
                         b"plant,date,trait,value,unit\n1-1,9999-12-31T23:59:59-12:00,plant_height,42,cm\n", h)
    assert manual.status_code == 422 and manual.json()["error"]["detail"]["problems"][0]["row"] == 2
    yields = _post_table(client, f"{API}/projects/{pid}/yields",
                         b"plant,harvested_at,fruit_count\n1-1,0001-01-01T00:00:00+05:00,3\n", h)
    assert yields.status_code == 422 and "outside the years" in yields.json()["error"]["message"]
    assert _count(sessions, EnvironmentReading) == 0 and _count(sessions, GrowthUpload) == 0
    window = client.get(f"{API}/projects/{pid}/environment/map", headers=h,
                        params={"variable": "light", "to": "9999-12-31T23:59:59-12:00"})
    assert window.status_code == 422 and "to: time" in window.json()["error"]["message"], window.text


def test_yield_upload_with_a_misspelt_column_or_an_empty_row_is_refused(client, world, sessions):
    pid, h = world["pid"], world["member"].headers
    for code in ("1-1", "1-2"):
        client.post(f"{API}/projects/{pid}/plants", json={"code": code}, headers=h)
    misspelt = _post_table(client, f"{API}/projects/{pid}/yields",
                           b"plant,fruit_count,fruit_wieght[g]\n1-1,10,1200\n1-2,8,900\n", h)
    assert misspelt.status_code == 422, misspelt.text
    problems = misspelt.json()["error"]["detail"]["problems"]
    assert [p["row"] for p in problems] == [2, 3] and "fruit_wieght[g]" in problems[0]["reason"]
    blank = _post_table(client, f"{API}/projects/{pid}/yields",
                        b"plant,fruit_count,fruit_weight[g]\n1-1,,\n1-2,8,900\n", h)
    assert blank.status_code == 422
    assert blank.json()["error"]["detail"]["problems"] == [{"row": 2, "reason": "no fruit_count or fruit_weight "
                                                                               "value"}]
    assert _count(sessions, YieldRecord) == 0 and _count(sessions, GrowthUpload) == 0


def test_readings_by_row_and_column_follow_a_layout_change(client, world, sessions):
    """A sensor given as row/column stands between the same plants after the spacing changes; one given in
    metres stays where it was given; maps and the listing use the current places."""
    pid, h = world["pid"], world["member"].headers
    data = _readings_csv(days=0.25)
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", data, h).status_code == 201
    metres = [{"timestamp": "2024-02-26T01:00:00Z", "sensor": "fixed", "x": 1.25, "y": 2.5, "variable": "co2",
               "value": 420, "unit": "ppm"}]
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", json.dumps(metres).encode(), h,
                       "application/json").status_code == 201
    changed = Layout.from_dict({**LAYOUT.as_dict(), "row_spacing": LAYOUT.row_spacing * 2,
                                "plant_spacing": LAYOUT.plant_spacing * 3, "origin": [0.5, 0.25]})
    assert client.put(f"{API}/projects/{pid}/layout", json=changed.as_dict(), headers=h).status_code == 200

    source = {r["sensor"]: (float(r["row"]), float(r["column"])) for r in sc.sensor_readings(LAYOUT, days=0.25)}
    got = client.get(f"{API}/projects/{pid}/environment/map", params={"variable": "light"}, headers=h)
    assert got.status_code == 200, got.text
    sensors = got.json()["sensors"]
    assert len(sensors) == len(source)
    for sensor in sensors:
        assert [sensor["x"], sensor["y"]] == pytest.approx(list(changed.position_rc(*source[sensor["name"]])))
    core = environment_map(parse_readings(data, layout=changed, name="r.csv"), changed, "light")
    np.testing.assert_allclose(np.array(got.json()["grid"]), core.grid, rtol=1e-9)

    listed = client.get(f"{API}/projects/{pid}/environment/readings", params={"limit": 1000},
                        headers=h).json()["items"]
    by_row = next(r for r in listed if r["sensor"] != "fixed")
    assert by_row["by_layout"] is True
    assert [by_row["x"], by_row["y"]] == pytest.approx(list(changed.position_rc(by_row["row"], by_row["column"])))
    fixed = next(r for r in listed if r["sensor"] == "fixed")
    assert fixed["by_layout"] is False and (fixed["x"], fixed["y"]) == (1.25, 2.5)
    with sessions() as session:  # what is stored: the upload's own row/column, and the flag
        flags = dict(session.execute(select(EnvironmentReading.sensor, EnvironmentReading.by_layout)).all())
    assert flags["fixed"] is False and all(v is True for k, v in flags.items() if k != "fixed")


def test_layout_and_map_grid_are_capped(client, world):
    pid, h = world["pid"], world["member"].headers
    big = client.put(f"{API}/projects/{pid}/layout", json={**LAYOUT.as_dict(), "rows": 3000, "columns": 3000},
                     headers=h)
    assert big.status_code == 422 and "9000000 plant positions, more than 100000" in big.json()["error"]["message"]
    assert client.get(f"{API}/projects/{pid}/layout", headers=h).json()["rows"] == LAYOUT.rows  # unchanged
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", _readings_csv(days=0.25),
                       h).status_code == 201
    fine = client.get(f"{API}/projects/{pid}/environment/map", params={"variable": "light", "resolution": 1e-9},
                      headers=h)
    assert fine.status_code == 200
    body = fine.json()
    assert max(len(body["x"]), len(body["y"])) <= 251 and body["resolution"] > 1e-3


def test_compare_skips_plants_without_a_place_and_takes_a_plant_filter(client, world, sessions):
    pid, member, h = world["pid"], world["member"].headers, world["viewer"].headers
    codes = ["1-1", "1-6", "2-2", "3-5", "4-1", "4-6"]
    observations = sc.cohort_observations(LAYOUT, codes, captures=5, seed=4)
    control = [{**r, "plant": "control"} for r in observations if r["plant"] == "1-1"]
    assert client.post(f"{API}/projects/{pid}/plants", json={"code": "control"}, headers=member).status_code == 201
    _insert_observations(sessions, pid, observations + control)
    data = _readings_csv()
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", data, member).status_code == 201
    got = client.get(f"{API}/projects/{pid}/growth/compare", params={"variable": "light"}, headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    assert body["skipped"] == [{"plant": "control", "reason": "not a row-column code of the layout, so it has no "
                                                              "place on the map"}]
    readings = parse_readings(data, layout=LAYOUT, name="r.csv")
    environment = plant_environment([environment_map(readings, LAYOUT, v) for v in readings.variables()])
    core = compare(parse_observations(observations), environment, "light", "plant_height")
    assert (body["groups"]["high"], body["groups"]["low"]) == (core["groups"]["high"], core["groups"]["low"])
    assert body["final"]["statistic"] == pytest.approx(core["final"]["statistic"], rel=1e-6)
    CompareOut.model_validate(body)  # the answer has the documented shape

    some = ["1-1", "1-6", "4-1", "4-6"]
    narrowed = client.get(f"{API}/projects/{pid}/growth/compare", headers=h,
                          params={"variable": "light", "plants": ",".join(some)})
    assert narrowed.status_code == 200, narrowed.text
    groups = narrowed.json()["groups"]
    assert sorted(groups["high"] + groups["low"] + groups["left_out"]) == some
    assert narrowed.json()["skipped"] == []
    core = compare(parse_observations(observations).subset(plants=some), environment, "light", "plant_height")
    assert narrowed.json()["final"]["p"] == pytest.approx(core["final"]["p"], rel=1e-6)
    absent = client.get(f"{API}/projects/{pid}/growth/compare", headers=h,
                        params={"variable": "light", "plants": "1-1,3-3"})
    assert absent.status_code == 422 and "3-3" in absent.json()["error"]["message"]


def test_compare_and_manual_report_are_documented_models(client, world):
    spec = client.get(f"{API}/openapi.json").json()
    paths = spec["paths"]

    def schema_ref(path: str) -> str:
        return paths[path]["get"]["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]

    assert schema_ref("/api/v1/projects/{project_id}/growth/compare").endswith("/CompareOut")
    assert schema_ref("/api/v1/projects/{project_id}/validation/manual/report").endswith("/ManualReportOut")
    schemas = spec["components"]["schemas"]
    assert {"groups", "curves", "final", "rate", "correlations", "yield", "skipped"} <= set(
        schemas["CompareOut"]["properties"])
    assert {"traits", "pairs", "unmatched", "tolerance_days"} <= set(schemas["ManualReportOut"]["properties"])
    assert "bland_altman" in schemas["TraitAccuracyOut"]["properties"]
    params = {p["name"] for p in paths["/api/v1/projects/{project_id}/growth/compare"]["get"]["parameters"]}
    assert "plants" in params


def test_selection_counts_a_repeated_variable_once(client, world):
    pid, h = world["pid"], world["viewer"].headers
    assert _post_table(client, f"{API}/projects/{pid}/environment/readings", _readings_csv(days=0.25),
                       world["member"].headers).status_code == 201
    once = client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 3, "variables": "light"},
                      headers=h).json()
    twice = client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 3, "variables": "light, light"},
                       headers=h).json()
    assert twice["variables"] == ["light"] and twice["choices"] == once["choices"]
    blank = client.get(f"{API}/projects/{pid}/environment/selection", params={"k": 3, "variables": " , "}, headers=h)
    assert blank.status_code == 422 and "names no variable" in blank.json()["error"]["message"]


# ----------------------------------------------------------------- auth


def test_roles_on_every_growth_route(client, world):
    """Every route of the three routers (from the OpenAPI description): no key 401, another project's key 404,
    a viewer reads (not 403) but cannot upload or change (403); each documented with a summary."""
    pid = world["pid"]
    spec = client.get(f"{API}/openapi.json").json()
    routes = sorted((method.upper(), path) for path, operations in spec["paths"].items()
                    for method, operation in operations.items()
                    if set(operation.get("tags", ())) & {"environment", "growth", "validation"})
    assert len(routes) == 19
    assert all(spec["paths"][path][method.lower()].get("summary") for method, path in routes)
    ids = {"project_id": pid, "plant_id": 1, "capture_id": 1, "upload_id": 1}
    for method, path in routes:
        url = path.format(**ids)
        assert client.request(method, url).status_code == 401, (method, path)
        assert client.request(method, url, headers=world["outsider"].headers).status_code == 404, (method, path)
        if path.endswith("/layout"):
            answer = client.request(method, url, headers=world["viewer"].headers, json=LAYOUT.as_dict())
        else:
            answer = client.request(method, url, headers={**world["viewer"].headers, "Content-Type": "text/csv"},
                                    content=b"plant,x\n", params={"variable": "light"})
        if method in ("POST", "PUT", "DELETE"):
            assert answer.status_code == 403, (method, path, answer.text)
        else:
            assert answer.status_code != 403, (method, path, answer.text)
