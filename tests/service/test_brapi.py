"""BrAPI v2 subset: answers validated against JSON-schema fragments of the BrAPI v2.1 specification (written from
the spec's schema files: the envelope, ObservationUnit, ObservationVariable with Trait/Method/Scale, Observation,
ObservationTable), the spec's filters and 0-based pagination, and project scoping with the same API keys."""

from __future__ import annotations

import csv
import io
import re
from datetime import datetime, timezone
from pathlib import Path

import jsonschema
import pytest

from phenomvs.store.db import transaction
from phenomvs.store.models import Observation

API, BRAPI = "/api/v1", "/brapi/v2"
TRAITS_MD = Path(__file__).resolve().parents[2].parent / "shared" / "docs" / "TRAITS.md"

S, NS, NI = {"type": "string"}, {"type": ["null", "string"]}, {"type": ["null", "integer"]}
PAGINATION = {"type": "object", "required": ["currentPage", "pageSize", "totalCount", "totalPages"],
              "properties": {k: {"type": "integer", "minimum": 0}
                             for k in ("currentPage", "pageSize", "totalCount", "totalPages")}}
METADATA = {"type": "object", "required": ["datafiles", "pagination", "status"], "properties": {
    "datafiles": {"type": "array", "items": {"type": "object", "required": ["fileURL"]}},
    "pagination": {"oneOf": [{"type": "null"}, PAGINATION]},
    "status": {"type": "array", "items": {"type": "object", "required": ["message", "messageType"], "properties": {
        "message": S, "messageType": {"enum": ["DEBUG", "ERROR", "WARNING", "INFO"]}}}}}}


def envelope(item: dict | None, *, paged: bool = True) -> dict:
    result = ({"type": "object", "required": ["data"], "properties": {"data": {"type": "array", "items": item}}}
              if item is not None else {"type": "object"})
    metadata = {**METADATA, "properties": {**METADATA["properties"], "pagination": PAGINATION}} if paged else METADATA
    return {"type": "object", "required": ["metadata", "result"], "properties": {
        "@context": {"type": ["null", "array"], "items": S}, "metadata": metadata, "result": result}}


ADDITIONAL_INFO = {"type": ["null", "object"], "additionalProperties": S}
COORD_TYPES = ["LONGITUDE", "LATITUDE", "PLANTED_ROW", "PLANTED_INDIVIDUAL", "GRID_ROW", "GRID_COL",
               "MEASURED_ROW", "MEASURED_COL", None]
OBSERVATION_UNIT = {"type": "object", "required": ["observationUnitDbId"], "properties": {
    "observationUnitDbId": S, "observationUnitName": NS, "germplasmDbId": NS, "germplasmName": NS, "studyDbId": NS,
    "studyName": NS, "trialDbId": NS, "trialName": NS, "programDbId": NS, "locationDbId": NS,
    "additionalInfo": ADDITIONAL_INFO, "observationUnitPosition": {"type": ["null", "object"], "properties": {
        "entryType": {"enum": ["CHECK", "TEST", "FILLER", None]},
        "observationLevel": {"type": ["null", "object"], "properties": {
            "levelName": NS, "levelOrder": NI, "levelCode": NS}},
        "observationLevelRelationships": {"type": ["null", "array"]},
        "positionCoordinateX": NS, "positionCoordinateXType": {"enum": COORD_TYPES},
        "positionCoordinateY": NS, "positionCoordinateYType": {"enum": COORD_TYPES}}}}}
VARIABLE = {"type": "object", "required": ["observationVariableDbId", "observationVariableName", "trait", "method",
                                           "scale"], "properties": {
    "observationVariableDbId": S, "observationVariableName": S, "additionalInfo": ADDITIONAL_INFO,
    "commonCropName": NS, "synonyms": {"type": ["null", "array"], "items": S},
    "trait": {"type": "object", "required": ["traitName"], "properties": {
        "traitDbId": NS, "traitName": S, "traitDescription": NS, "entity": NS, "attribute": NS, "traitClass": NS,
        "mainAbbreviation": NS}},
    "method": {"type": "object", "required": ["methodName"], "properties": {
        "methodDbId": NS, "methodName": S, "description": NS, "methodClass": NS, "formula": NS,
        "bibliographicalReference": NS}},
    "scale": {"type": "object", "required": ["scaleDbId", "scaleName"], "properties": {
        "scaleDbId": S, "scaleName": S, "units": NS, "decimalPlaces": NI,
        "dataType": {"enum": ["Code", "Date", "Duration", "Nominal", "Numerical", "Ordinal", "Text", None]}}}}}
OBSERVATION = {"type": "object", "required": ["observationDbId"], "properties": {
    "observationDbId": S, "observationUnitDbId": NS, "observationUnitName": NS, "observationVariableDbId": NS,
    "observationVariableName": NS, "observationTimeStamp": {"type": ["null", "string"], "format": "date-time"},
    "value": NS, "germplasmDbId": NS, "germplasmName": NS, "studyDbId": NS, "collector": NS, "uploadedBy": NS,
    "additionalInfo": ADDITIONAL_INFO, "season": {"type": ["null", "object"], "required": ["seasonDbId"],
                                                  "properties": {"seasonDbId": S, "seasonName": NS, "year": NI}}}}
HEADER_ROW = ["observationTimeStamp", "observationUnitDbId", "observationUnitName", "studyDbId", "studyName",
              "germplasmDbId", "germplasmName", "positionCoordinateX", "positionCoordinateY", "year", "field", "plot",
              "sub-plot", "plant", "pot", "block", "entry", "rep"]
TABLE = {"type": "object", "required": ["metadata", "result"], "properties": {
    "metadata": METADATA, "result": {"type": "object", "required": ["headerRow", "observationVariables", "data"],
                                     "properties": {
        "headerRow": {"type": "array", "items": {"enum": HEADER_ROW}},
        "observationVariables": {"type": "array", "items": {"type": "object", "properties": {
            "observationVariableDbId": S, "observationVariableName": S}}},
        "data": {"type": "array", "items": {"type": "array", "items": S}}}}}}
SERVERINFO = {"type": "object", "required": ["calls"], "properties": {"calls": {"type": "array", "items": {
    "type": "object", "required": ["methods", "service", "versions"], "properties": {
        "service": S, "methods": {"type": "array", "items": {"enum": ["GET", "POST", "PUT", "DELETE"]}},
        "versions": {"type": "array", "items": {"enum": ["2.0", "2.1", "2.2"]}},
        "dataTypes": {"type": "array", "items": S}, "contentTypes": {"type": "array", "items": S}}}}}}


def valid(body: dict, schema: dict) -> dict:
    jsonschema.Draft202012Validator(schema, format_checker=jsonschema.FormatChecker()).validate(body)
    return body


@pytest.fixture
def lab(client, accounts, sessions):
    """Project A: 3 plants (row/column), 2 captures of plant 1 and one of plant 2 with stored traits; project B
    apart, its own admin; a viewer of A."""
    admin = accounts.user()
    h = admin.headers
    a = client.post(f"{API}/projects", json={"name": "tomato 2026"}, headers=h).json()["id"]
    plants = [client.post(f"{API}/projects/{a}/plants", headers=h, json={
        "code": f"{r}-{c}", "row": r, "column": c, "cultivar": "Ailsa Craig"}).json()["id"]
        for r, c in ((10, 53), (10, 54), (11, 1))]
    times = [datetime(2026, 5, 1, 9, tzinfo=timezone.utc), datetime(2026, 5, 8, 9, tzinfo=timezone.utc)]

    def capture(plant, when):
        return client.post(f"{API}/projects/{a}/captures", headers=h, json={
            "plant_id": plant, "captured_at": when.isoformat(), "source": "cloud"}).json()["id"]

    values = [(plants[0], times[0], {"plant_height": 0.5, "node_number": 9, "internode_lengths": [0.06, 0.05]}),
              (plants[0], times[1], {"plant_height": 0.6, "node_number": 10, "leaves.length": [0.3]}),
              (plants[1], times[1], {"plant_height": 0.45})]
    units = {"plant_height": "m", "node_number": "count", "internode_lengths": "m", "leaves.length": "m"}
    with transaction(sessions) as session:
        for plant, when, traits in values:
            cap = capture(plant, when)
            for trait, value in traits.items():
                for element, v in enumerate(value if isinstance(value, list) else [value]):
                    session.add(Observation(project_id=a, plant_id=plant, capture_id=cap, captured_at=when,
                                            trait=trait, element=element, value=float(v), unit=units[trait]))
    outsider = accounts.user()
    b = client.post(f"{API}/projects", json={"name": "other lab"}, headers=outsider.headers).json()["id"]
    client.post(f"{API}/projects/{b}/plants", json={"code": "x"}, headers=outsider.headers)
    viewer = accounts.user(project_id=a, role="viewer")
    return {"a": a, "b": b, "plants": plants, "admin": admin, "viewer": viewer, "outsider": outsider}


def test_serverinfo_lists_the_calls(client, lab):
    body = valid(client.get(f"{BRAPI}/serverinfo", headers=lab["viewer"].headers).json(), envelope(None, paged=False))
    valid(body["result"], SERVERINFO)
    assert {c["service"] for c in body["result"]["calls"]} >= {"serverinfo", "observationunits", "variables",
                                                                "observations", "observations/table"}
    assert client.get(f"{BRAPI}/serverinfo").status_code == 401


def test_observation_units_are_plants_with_grid_positions(client, lab):
    body = valid(client.get(f"{BRAPI}/observationunits", headers=lab["viewer"].headers).json(),
                 envelope(OBSERVATION_UNIT))
    units = body["result"]["data"]
    assert [u["observationUnitName"] for u in units] == ["10-53", "10-54", "11-1"]
    first = units[0]
    assert first["studyDbId"] == first["trialDbId"] == str(lab["a"]) and first["studyName"] == "tomato 2026"
    position = first["observationUnitPosition"]
    assert (position["positionCoordinateY"], position["positionCoordinateYType"]) == ("10", "GRID_ROW")
    assert (position["positionCoordinateX"], position["positionCoordinateXType"]) == ("53", "GRID_COL")
    assert position["observationLevel"]["levelName"] == "plant"
    paged = client.get(f"{BRAPI}/observationunits", params={"page": 1, "pageSize": 2},
                       headers=lab["viewer"].headers).json()
    assert paged["metadata"]["pagination"] == {"currentPage": 1, "pageSize": 2, "totalCount": 3, "totalPages": 2}
    assert [u["observationUnitName"] for u in paged["result"]["data"]] == ["11-1"]


def test_variables_cover_every_trait_of_the_contract(client, lab):
    body = valid(client.get(f"{BRAPI}/variables", headers=lab["viewer"].headers).json(), envelope(VARIABLE))
    variables = {v["observationVariableDbId"]: v for v in body["result"]["data"]}
    if TRAITS_MD.is_file():
        keys = set(re.findall(r"^\| `([a-z_]+(?:\[\]\.[a-z_]+)?)` \|", TRAITS_MD.read_text(), re.M))
        assert len(keys) >= 25
        missing = {k.replace("[].", ".") for k in keys} - set(variables)
        assert not missing, f"TRAITS.md traits without a BrAPI variable: {sorted(missing)}"
    height = variables["plant_height"]
    assert height["scale"]["units"] == "m" and height["scale"]["dataType"] == "Numerical"
    assert "ground plane" in height["trait"]["traitDescription"]
    assert variables["canopy_area"]["method"]["formula"] == "plant_width * plant_depth"
    assert variables["node_number"]["scale"]["decimalPlaces"] == 0
    observed = client.get(f"{BRAPI}/variables", params={"studyDbId": lab["a"]}, headers=lab["viewer"].headers).json()
    assert {v["observationVariableDbId"] for v in observed["result"]["data"]} == {
        "plant_height", "node_number", "internode_lengths", "leaves.length"}


def test_observations_filters_pagination_and_capture_time(client, lab):
    h = lab["viewer"].headers
    body = valid(client.get(f"{BRAPI}/observations", headers=h).json(), envelope(OBSERVATION))
    data = body["result"]["data"]
    assert body["metadata"]["pagination"]["totalCount"] == len(data) == 8
    heights = [o for o in data if o["observationVariableDbId"] == "plant_height"]
    assert sorted((o["observationUnitName"], o["observationTimeStamp"], o["value"]) for o in heights) == [
        ("10-53", "2026-05-01T09:00:00Z", "0.5"), ("10-53", "2026-05-08T09:00:00Z", "0.6"),
        ("10-54", "2026-05-08T09:00:00Z", "0.45")]
    assert {o["value"] for o in data if o["observationVariableDbId"] == "node_number"} == {"9", "10"}
    internodes = sorted((o["additionalInfo"]["element"], o["value"]) for o in data
                        if o["observationVariableDbId"] == "internode_lengths")
    assert internodes == [("0", "0.06"), ("1", "0.05")]

    def count(**params):
        answer = client.get(f"{BRAPI}/observations", params=params, headers=h)
        assert answer.status_code == 200, answer.text
        return answer.json()["metadata"]["pagination"]["totalCount"]

    assert count(observationVariableDbId="plant_height") == 3
    assert count(observationUnitDbId=str(lab["plants"][0])) == 7
    assert count(observationTimeStampRangeStart="2026-05-05T00:00:00Z") == 4
    assert count(observationTimeStampRangeEnd="2026-05-01T09:00:00Z", observationVariableDbId="plant_height") == 1
    assert count(studyDbId=str(lab["a"])) == count(trialDbId=str(lab["a"])) == 8
    assert count(seasonDbId="2026") == 8 and count(seasonDbId="2025") == 0
    pages = [client.get(f"{BRAPI}/observations", params={"page": p, "pageSize": 3}, headers=h).json() for p in (0, 1, 2)]
    ids = [o["observationDbId"] for page in pages for o in page["result"]["data"]]
    assert len(ids) == len(set(ids)) == 8 and pages[2]["metadata"]["pagination"]["totalPages"] == 3
    assert client.get(f"{BRAPI}/observations", params={"pageSize": 0}, headers=h).status_code == 422


def test_observations_table_json_and_csv(client, lab):
    h = lab["viewer"].headers
    body = valid(client.get(f"{BRAPI}/observations/table", headers=h).json(), TABLE)
    result = body["result"]
    header = result["headerRow"]
    names = [v["observationVariableDbId"] for v in result["observationVariables"]]
    assert names == ["plant_height", "node_number", "internode_lengths", "leaves.length"]
    assert len(result["data"]) == 3 and all(len(row) == len(header) + len(names) for row in result["data"])
    first = dict(zip(header + names, result["data"][0]))
    assert first["observationUnitName"] == "10-53" and first["observationTimeStamp"] == "2026-05-01T09:00:00Z"
    assert (first["positionCoordinateX"], first["positionCoordinateY"]) == ("53", "10")
    assert (first["plant_height"], first["internode_lengths"], first["leaves.length"]) == ("0.5", "0.06;0.05", "")
    text = client.get(f"{BRAPI}/observations/table", headers={**h, "Accept": "text/csv"})
    assert text.status_code == 200 and text.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(text.text)))
    assert rows[0] == header + names and rows[1:] == result["data"]
    tsv = client.get(f"{BRAPI}/observations/table", headers={**h, "Accept": "text/tsv"}).text
    assert tsv.splitlines()[0].split("\t") == header + names
    assert client.get(f"{BRAPI}/observations/table", headers={**h, "Accept": "image/png"}).status_code == 406


def test_a_key_sees_only_its_projects(client, lab):
    out = lab["outsider"].headers
    units = client.get(f"{BRAPI}/observationunits", headers=out).json()["result"]["data"]
    assert [u["observationUnitName"] for u in units] == ["x"]
    assert client.get(f"{BRAPI}/observations", headers=out).json()["metadata"]["pagination"]["totalCount"] == 0
    for call in ("observations", "observationunits", "observations/table"):
        answer = client.get(f"{BRAPI}/{call}", params={"studyDbId": lab["a"]}, headers=out)
        assert answer.status_code == 200 and answer.json()["result"]["data"] == [], call
    assert client.get(f"{BRAPI}/observations", headers={"Authorization": "Bearer wrong"}).status_code == 401
