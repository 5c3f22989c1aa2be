"""Observation, manual-measurement and yield uploads: units to SI, bad records all reported."""

import numpy as np
import pytest

from phenomvs.growth import UploadError, parse_observations, parse_yield
from phenomvs.growth.observations import observations_from_result
from phenomvs.growth.tables import parse_time


def test_units_to_si_and_dates():
    text = ("plant,captured_at,trait,value,unit\n"
            "1-1,2024-03-04T10:00:00+01:00,plant_height,35.5,cm\n"
            "1-1,2024-03-04,canopy_area,1200,cm²\n"
            "1-1,2024-03-04T10:00:00Z,plant_volume,12,L\n"
            "1-1,2024-03-04T10:00:00Z,leaf_number,11,\n")
    obs = parse_observations(text, name="obs.csv")
    assert obs.value.tolist() == pytest.approx([0.355, 0.12, 0.012, 11.0])
    assert obs.time[0] == parse_time("2024-03-04T09:00:00Z")
    assert obs.time[1] == parse_time("2024-03-04T12:00:00Z")  # a bare date is its noon (UTC without a zone)
    assert set(obs.traits()) == {"plant_height", "canopy_area", "plant_volume", "leaf_number"}


def test_every_bad_record_reported():
    records = [
        {"plant": "1-1", "captured_at": "2024-03-04T10:00:00Z", "trait": "plant_height", "value": 0.3, "unit": "m"},
        {"plant": "1-1", "captured_at": "2024-03-04T10:00:00Z", "trait": "plant_height", "value": 0.3, "unit": "m"},
        {"plant": "", "captured_at": "2024-03-04T10:00:00Z", "trait": "plant_height", "value": 0.3, "unit": "m"},
        {"plant": "1-2", "captured_at": "2024-03-04T10:00:00Z", "trait": "height", "value": 0.3, "unit": "m"},
        {"plant": "1-2", "captured_at": "2024-03-04T10:00:00Z", "trait": "plant_height", "value": 3, "unit": "kg"},
        {"plant": "1-2", "captured_at": "2024-03-04T10:00:00Z", "trait": "leaf_number", "value": 2.5, "unit": ""},
        {"plant": "1-2", "trait": "plant_height", "value": -1, "unit": "m"},
    ]
    with pytest.raises(UploadError) as caught:
        parse_observations(records, name="obs.json")
    reasons = {p["row"]: p["reason"] for p in caught.value.problems}
    assert sorted(reasons) == [2, 3, 4, 5, 6, 7]
    assert "repeats 1-1 plant_height" in reasons[2] and "record 1" in reasons[2]
    assert reasons[3] == "no plant"
    assert "unknown trait 'height'" in reasons[4]
    assert "plant_height is in m, not 'kg'" in reasons[5]
    assert "whole number" in reasons[6]
    assert "no captured_at time" in reasons[7] and "cannot be negative" in reasons[7]
    assert str(caught.value).startswith("obs.json: 6 bad records, nothing imported: record 2:")
    assert caught.value.as_dict()["problems"][0]["row"] == 2


def test_yield_wide_and_summed():
    y = parse_yield("plant,harvested_at,fruit_count,fruit_weight[g]\n"
                    "1-1,2024-05-01,10,1200\n1-1,2024-05-08,5,500\n1-2,,7,\n", name="yield.csv")
    assert y.total("fruit_weight") == {"1-1": pytest.approx(1.7)}  # two harvests, g -> kg
    assert y.total("fruit_count") == {"1-1": 15.0, "1-2": 7.0}
    assert y.final("fruit_weight") == {"1-1": pytest.approx(0.5)}  # the latest harvest
    undated = parse_yield([{"plant": "1-1", "fruit_count": 4}, {"plant": "1-2", "fruit_count": 9}])
    assert undated.total("fruit_count") == {"1-1": 4.0, "1-2": 9.0}
    assert np.all(np.isnan(undated.time))


def test_observations_from_a_result_object():
    result = {"plant_height": 0.8, "plant_width": None, "leaf_number": 11, "internode_lengths": [0.05],
              "quality": {}}
    rows = observations_from_result("2-3", "2024-03-04T10:00:00Z", result)
    assert [(r["trait"], r["value"]) for r in rows] == [("plant_height", 0.8), ("leaf_number", 11.0)]
    assert len(parse_observations(rows)) == 2


def test_reads_the_store_series_export():
    from datetime import datetime, timezone

    rows = [
        {"plant_id": 1, "plant_code": "1-1", "trait": "plant_height", "element": 0,
         "captured_at": datetime(2024, 3, 4, 10, tzinfo=timezone.utc), "value": 0.3, "unit": "m"},
        {"plant_id": 1, "plant_code": "1-1", "trait": "internode_lengths", "element": 1,
         "captured_at": datetime(2024, 3, 4, 10, tzinfo=timezone.utc), "value": 0.05, "unit": "m"},
    ]
    obs = parse_observations(rows)
    assert obs.plant.tolist() == ["1-1"] and obs.skipped == 1
    assert obs.time[0] == parse_time("2024-03-04T10:00:00Z")


def test_yield_columns_and_rows_are_never_dropped():
    """A misspelt column would lose every weight, a row with no value would lose a harvest: both refused."""
    with pytest.raises(UploadError) as caught:
        parse_yield("plant,fruit_count,fruit_wieght[g]\n1-1,10,1200\n1-2,8,900\n", name="y.csv")
    problems = caught.value.problems
    assert [p["row"] for p in problems] == [2, 3]
    assert all("column 'fruit_wieght[g]' is not a yield column" in p["reason"] for p in problems)
    with pytest.raises(UploadError) as caught:
        parse_yield("plant,harvested_at,fruit_count,fruit_weight[g]\n1-1,2024-05-01,,\n1-2,2024-05-01,8,900\n"
                    "1-3,2024-05-01,x,\n", name="y.csv")
    reasons = {p["row"]: p["reason"] for p in caught.value.problems}
    assert set(reasons) == {2, 4}  # numbered by the line, not by the observations a line makes
    assert reasons[2] == "no fruit_count or fruit_weight value" and "'x' is not a number" in reasons[4]
    with pytest.raises(UploadError, match="record 2: column 'weight' is not a yield column"):
        parse_yield([{"plant": "1-1", "fruit_count": 3}, {"plant": "1-2", "weight": 3}])
    half = parse_yield("plant,fruit_count,fruit_weight[g]\n1-1,10,\n1-2,,900\n", name="y.csv")
    assert half.total("fruit_count") == {"1-1": 10.0} and half.total("fruit_weight") == {"1-2": pytest.approx(0.9)}


def test_observation_times_outside_the_years_held_are_bad_records():
    from datetime import datetime, timedelta, timezone

    far = datetime(9999, 12, 31, 23, 0, tzinfo=timezone(timedelta(hours=-12)))
    records = [{"plant": "1-1", "captured_at": "0001-01-01T00:00:00+05:00", "trait": "plant_height", "value": 1},
               {"plant": "1-1", "captured_at": far, "trait": "plant_height", "value": 1},
               {"plant": "1-1", "time": 1e13, "trait": "plant_height", "value": 1},
               {"plant": "1-1", "captured_at": "2024-03-01", "trait": "plant_height", "value": 1}]
    with pytest.raises(UploadError) as caught:
        parse_observations(records)
    assert [p["row"] for p in caught.value.problems] == [1, 2, 3]
    assert all("outside the years 1900 to 2199" in p["reason"] for p in caught.value.problems)
