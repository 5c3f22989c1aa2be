"""Greenhouse layout and sensor readings: positions, units, time zones, uploads rejected whole."""

import json

import numpy as np
import pytest

from phenomvs.errors import PhenoMVSError
from phenomvs.growth import Layout, UploadError, load_layout, parse_code, parse_readings
from phenomvs.growth.layout import Landmark
from phenomvs.growth.tables import parse_time


@pytest.fixture()
def layout():
    return Layout(rows=4, columns=6, row_spacing=1.6, plant_spacing=0.5, origin=(2.0, 1.0),
                  landmarks=(Landmark("fan", "fan", ((5.0, 3.0),)),))


def test_positions_and_codes(layout):
    assert np.allclose(layout.position("1-1"), [2.0, 1.0])
    assert np.allclose(layout.position("3-5"), [2.0 + 4 * 0.5, 1.0 + 2 * 1.6])
    assert layout.nearest_code([3.9, 4.3]) == "3-5"
    assert len(layout.codes()) == 24 and layout.codes()[6] == "2-1"
    with pytest.raises(PhenoMVSError, match="outside the layout"):
        layout.position("5-1")
    with pytest.raises(PhenoMVSError, match="row-column"):
        parse_code("A3")


def test_orientation_rotates_the_rows():
    turned = Layout(rows=2, columns=3, row_spacing=2.0, plant_spacing=1.0, origin=(0.0, 0.0), orientation_deg=90.0)
    assert np.allclose(turned.position("1-3"), [0.0, 2.0])  # along a row: +y
    assert np.allclose(turned.position("2-1"), [-2.0, 0.0])  # next row: -x


def test_layout_file_round_trip(tmp_path, layout):
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(layout.as_dict()))
    again = load_layout(path)
    assert again.as_dict() == layout.as_dict()
    path.write_text(json.dumps({"rows": 2, "columns": 2, "row_spacing": -1, "plant_spacing": 1}))
    with pytest.raises(PhenoMVSError, match="row_spacing"):
        load_layout(path)
    (tmp_path / "l.yaml").write_text("rows: 2\ncolumns: 3\nrow_spacing: 1.5\nplant_spacing: 0.4\n")
    assert load_layout(tmp_path / "l.yaml").columns == 3


def test_wide_csv_with_units_and_locations(layout):
    text = ("timestamp,sensor,row,column,x,y,temperature[°F],humidity[%],light[klx]\n"
            "2024-03-05T10:00:00+01:00,s1,1,1,,,68,60,20\n"
            "# a comment line\n"
            "2024-03-05T09:30:00Z,s2,,,4.0,2.5,77,55,\n")
    r = parse_readings(text.encode(), layout, name="r.csv")
    assert len(r) == 5  # s2 has no light reading (empty cell)
    assert r.units == {"temperature": "°C", "humidity": "%", "light": "lx"}
    t = r.value[(r.variable == "temperature")]
    assert np.allclose(sorted(t), [20.0, 25.0])  # 68 °F, 77 °F
    assert r.value[r.variable == "light"][0] == pytest.approx(20_000.0)
    assert r.time[0] == parse_time("2024-03-05T09:00:00Z")
    s1 = r.sensor == "s1"
    assert np.allclose(r.x[s1], 2.0) and np.allclose(r.y[s1], 1.0)


def test_long_json_and_time_zones(layout):
    records = [
        {"timestamp": "2024-07-01 12:00", "plant": "2-3", "variable": "temperature", "value": 300.15, "unit": "K"},
        {"timestamp": "2024-07-01T12:00:00", "x": 1, "y": 1, "variable": "co2", "value": 800, "unit": "ppm"},
    ]
    r = parse_readings(records, layout, timezone="Europe/Madrid")
    assert r.time[0] == parse_time("2024-07-01T10:00:00Z")  # CEST is UTC+2 in July
    assert r.value[0] == pytest.approx(27.0)
    assert np.allclose([r.x[0], r.y[0]], layout.position("2-3"))
    assert r.units["co2"] == "ppm"
    again = parse_readings(r.to_records(), layout)
    assert np.allclose(again.value, r.value) and np.allclose(again.time, r.time)


def test_every_bad_row_reported_and_nothing_imported(layout):
    text = ("timestamp,row,column,temperature[°C],humidity[%]\n"
            "2024-03-05T10:00:00Z,1,1,21.0,60\n"  # good
            "2024-03-05T10:00:00,1,2,21.0,60\n"  # no time zone
            "2024-03-05T10:00:00Z,9,2,21.0,60\n"  # outside the layout
            "yesterday,1,3,21.0,60\n"  # not ISO
            "2024-03-05T10:00:00Z,1,4,warm,160\n"  # not a number; humidity > 100 %
            "2024-03-05T10:00:00Z,1,5\n"  # missing fields
            "2024-03-05T10:00:00Z,1,6,21.0,60\n")  # good
    with pytest.raises(UploadError) as caught:
        parse_readings(text, layout, name="readings.csv")
    problems = caught.value.problems
    assert [p["row"] for p in problems] == [3, 4, 5, 6, 7]  # the CSV lines, header = line 1
    reasons = {p["row"]: p["reason"] for p in problems}
    assert "time zone" in reasons[3]
    assert "outside the layout" in reasons[4]
    assert "ISO 8601" in reasons[5]
    assert "'warm' is not a number" in reasons[6] and "plausible range" in reasons[6]
    assert "3 fields" in reasons[7]
    message = str(caught.value)
    assert message.startswith("readings.csv: 5 bad lines, nothing imported: line 3:") and "\n" not in message


def test_units_refused(layout):
    records = [
        {"timestamp": "2024-03-05T10:00:00Z", "x": 0, "y": 0, "variable": "light", "value": 5, "unit": "candela"},
        {"timestamp": "2024-03-05T10:00:00Z", "x": 0, "y": 0, "variable": "humidity", "value": 20, "unit": "°C"},
        {"timestamp": "2024-03-05T10:00:00Z", "x": 0, "y": 0, "variable": "light", "value": 20000, "unit": "lx"},
        {"timestamp": "2024-03-05T11:00:00Z", "x": 0, "y": 0, "variable": "light", "value": 400, "unit": "umol/m2/s"},
        {"timestamp": "2024-03-05T11:00:00Z", "x": 0, "y": 0, "row": 1, "column": 1, "variable": "co2",
         "value": 400, "unit": "ppm"},
    ]
    with pytest.raises(UploadError) as caught:
        parse_readings(records, layout)
    reasons = {p["row"]: p["reason"] for p in caught.value.problems}
    assert set(reasons) == {1, 2, 4, 5}
    assert "unknown unit 'candela'" in reasons[1]
    assert "humidity cannot be in '°C'" in reasons[2]
    assert "one quantity per variable" in reasons[4]  # photon flux after illuminance
    assert "location needs" in reasons[5]
    with pytest.raises(UploadError, match="column 'temperature' needs its unit"):
        parse_readings("timestamp,x,y,temperature\n2024-03-05T10:00:00Z,0,0,21\n", layout)


def test_window_and_sensor_values(layout):
    records = [{"timestamp": f"2024-03-05T{h:02d}:00:00Z", "sensor": s, "x": x, "y": 0.0, "variable": "temperature",
                "value": v + h, "unit": "°C"} for h in range(4) for s, x, v in (("a", 0.0, 20.0), ("b", 3.0, 24.0))]
    r = parse_readings(records)
    sv = r.sensor_values("temperature", start=parse_time("2024-03-05T01:00:00Z"),
                         end=parse_time("2024-03-05T02:00:00Z"))
    assert sv.names == ["a", "b"] and np.allclose(sv.values, [21.5, 25.5]) and list(sv.counts) == [2, 2]
    assert np.allclose(r.sensor_values("temperature", statistic="max").values, [23.0, 27.0])
    with pytest.raises(PhenoMVSError, match="no readings of .light.; the upload has temperature"):
        r.sensor_values("light")
    with pytest.raises(PhenoMVSError, match="no readings of temperature in the window"):
        r.sensor_values("temperature", start=parse_time("2025-01-01T00:00:00Z"))


@pytest.mark.parametrize("moment", ["0001-01-01T00:00:00+05:00", "9999-12-31T23:59:59-12:00",
                                    "1899-12-31T23:59:59Z", "2200-01-01T00:00:00Z"])
def test_a_time_outside_the_years_held_is_a_bad_row(moment):
    """Year 1 at +05:00 and year 9999 at -12:00 are ISO times that no UTC datetime holds: a bad row, no crash."""
    good = "2024-03-05T10:00:00Z,1,1,4\n"
    with pytest.raises(UploadError) as caught:
        parse_readings(f"timestamp,x,y,light[lx]\n{good}{moment},1,1,4\n{good}".encode(), name="r.csv")
    assert [p["row"] for p in caught.value.problems] == [3]
    assert "outside the years 1900 to 2199" in caught.value.problems[0]["reason"]
    assert parse_time("1900-01-01T00:00:00Z") == pytest.approx(-2208988800.0)  # the first second held
    with pytest.raises(ValueError, match="outside the years"):
        parse_time("1899-12-31T23:59:59Z")


def test_other_variables_keep_their_own_units():
    """Units outside the table are kept as given, unconverted, and never mixed with another unit."""
    text = ("timestamp,x,y,soil_moisture[m³/m³],leaf_wetness[min],par[µmol/m²/s]\n"
            "2024-03-01T12:00:00Z,1,1,0.3,12,400\n2024-03-01T13:00:00Z,1,1,0.31,,410\n")
    r = parse_readings(text.encode(), name="r.csv")
    assert r.units == {"soil_moisture": "m³/m³", "leaf_wetness": "min", "par": "µmol m⁻² s⁻¹"}
    assert np.allclose(r.value[r.variable == "soil_moisture"], [0.3, 0.31])
    assert r.value[r.variable == "leaf_wetness"].tolist() == [12.0]
    records = [{"timestamp": "2024-03-01T12:00:00Z", "x": 0, "y": 0, "variable": "leaf_wetness", "value": 12,
                "unit": "min"},
               {"timestamp": "2024-03-01T13:00:00Z", "x": 0, "y": 0, "variable": "leaf_wetness", "value": 0.2,
                "unit": "h"},
               {"timestamp": "2024-03-01T13:00:00Z", "x": 0, "y": 0, "variable": "dew", "value": 1,
                "unit": "x" * 40},
               {"timestamp": "2024-03-01T13:00:00Z", "x": 0, "y": 0, "variable": "dew", "value": 1, "unit": "a\x07b"},
               {"timestamp": "2024-03-01T13:00:00Z", "x": 0, "y": 0, "variable": "temperature", "value": 1,
                "unit": "furlong"}]
    with pytest.raises(UploadError) as caught:
        parse_readings(records)
    reasons = {p["row"]: p["reason"] for p in caught.value.problems}
    assert set(reasons) == {2, 3, 4, 5}
    assert "one quantity per variable" in reasons[2]  # min, then h: not converted into each other
    assert "longer than 32" in reasons[3] and "printable" in reasons[4]
    assert "unknown unit 'furlong'" in reasons[5]  # a well-known variable keeps its quantities


def test_a_quoted_line_break_stays_in_its_cell():
    text = ('# comment\ntimestamp,x,y,sensor,light[lx]\n2024-03-01T12:00:00Z,1,1,"north\nwall",3\n\n'
            "2024-03-01T13:00:00Z,1,1,b,4\n2024-03-01T14:00:00Z,1,1\n")
    with pytest.raises(UploadError) as caught:
        parse_readings(text.encode(), name="r.csv")
    assert caught.value.problems == [{"row": 7, "reason": "has 3 fields, the header has 5"}]  # lines counted right
    r = parse_readings(text.rsplit("2024-03-01T14", 1)[0].encode(), name="r.csv")
    assert sorted(r.sensor.tolist()) == ["b", "north\nwall"]


def test_readings_by_row_and_column_follow_a_changed_layout(layout):
    records = [{"timestamp": "2024-03-05T10:00:00Z", "row": 2, "column": 3.5, "light[lx]": 100},
               {"timestamp": "2024-03-05T10:00:00Z", "plant": "4-6", "light[lx]": 200},
               {"timestamp": "2024-03-05T10:00:00Z", "x": 3.0, "y": 2.0, "light[lx]": 300}]
    r = parse_readings(records, layout)
    assert r.by_layout().tolist() == [True, True, False]
    assert np.allclose(r.row[:2], [2, 4]) and np.allclose(r.column[:2], [3.5, 6]) and np.isnan(r.row[2])
    wider = Layout(rows=4, columns=6, row_spacing=3.0, plant_spacing=1.0, origin=(0.0, 0.0), orientation_deg=90)
    moved = r.placed(wider)
    assert np.allclose([moved.x[0], moved.y[0]], wider.position_rc(2, 3.5))
    assert np.allclose([moved.x[1], moved.y[1]], wider.position("4-6"))
    assert (moved.x[2], moved.y[2]) == (3.0, 2.0)  # given in metres: stays
    assert np.allclose([r.x[0], r.y[0]], layout.position_rc(2, 3.5))  # the original is untouched


def test_layout_size_is_capped():
    Layout(rows=100, columns=1000, row_spacing=1.0, plant_spacing=0.5)  # 100 000 positions: the most
    with pytest.raises(PhenoMVSError, match="100001 plant positions, more than 100000"):
        Layout(rows=100_001, columns=1, row_spacing=1.0, plant_spacing=0.5)
    with pytest.raises(PhenoMVSError, match="more than 100000"):
        Layout.from_dict({"rows": 3000, "columns": 3000, "row_spacing": 1.6, "plant_spacing": 0.5})
