"""Environment maps, plant selection and the synthetic greenhouse they are scored on."""

import json

import numpy as np
import pytest

from phenomvs.errors import PhenoMVSError
from phenomvs.growth import parse_readings
from phenomvs.growth import synth_climate as sc
from phenomvs.growth.maps import environment_map, map_png, plant_environment
from phenomvs.growth.selection import coverage, select_plants


@pytest.fixture(scope="module")
def greenhouse():
    layout = sc.greenhouse_layout(rows=4, columns=8)
    readings = parse_readings(sc.sensor_readings(layout, days=2, step_hours=1.0, seed=3), layout)
    return layout, readings


def test_synthetic_readings_have_the_designed_daily_means(greenhouse):
    layout, readings = greenhouse
    sv = readings.sensor_values("temperature")
    truth = sc.true_daily_mean(layout, sv.xy, "temperature")
    # 24 readings each over whole days: the diurnal swing averages out, noise 0.3 °C / sqrt(24).
    assert np.abs(sv.values - truth).max() < 0.25
    light = readings.sensor_values("light")
    assert light.values[np.argmin(light.xy[:, 1])] > 1.5 * light.values[np.argmax(light.xy[:, 1])]  # south bright


@pytest.mark.parametrize("method,within", [("idw", 0.15), ("kriging", 0.15), ("universal", 0.05)])
def test_map_against_the_true_field(greenhouse, method, within):
    layout, readings = greenhouse
    env = environment_map(readings, layout, "light", method=method)
    truth = sc.true_daily_mean(layout, layout.positions(), "light")
    est = np.array([env.plants[c] for c in layout.codes()])
    span = truth.max() - truth.min()
    # 12 sensors over 32 plants: every plant within 15 % of the range; with the linear drift the
    # south-north gradient is captured (what is left is the sensors' noise), within 5 %.
    assert np.abs(est - truth).max() < within * span
    assert env.grid.shape == (len(env.y), len(env.x))
    assert env.loo["n"] == 12 and env.loo["rmse"] > 0
    d = json.loads(json.dumps(env.as_dict()))  # JSON-able as is
    assert d["unit"] == "lx" and len(d["grid"]) == len(d["y"]) and len(d["grid"][0]) == len(d["x"])
    assert d["window"]["start"].endswith("Z") and len(d["sensors"]) == 12


def test_map_png_has_the_parts(greenhouse, tmp_path):
    layout, readings = greenhouse
    env = environment_map(readings, layout, "temperature", resolution=0.5)
    data = map_png(env, layout, tmp_path / "m.png", highlight=["1-1", "4-8"])
    assert data[:4] == b"\x89PNG" and (tmp_path / "m.png").stat().st_size == len(data)


def test_selection_spans_the_range(greenhouse):
    layout, readings = greenhouse
    maps = [environment_map(readings, layout, v) for v in ("light", "temperature")]
    env = plant_environment(maps)
    choices = select_plants(env, 4, units=readings.units)
    codes = [c.code for c in choices]
    assert len(set(codes)) == 4
    # Two independent gradients (light south -> north, temperature west -> east): the four corners.
    corners = {"1-1", "1-8", "4-1", "4-8"}
    assert set(codes) == corners
    assert all(c.reason for c in choices) and "SD" in choices[1].reason and choices[1].nearest in codes[:1]
    spans = coverage(env, codes, ["light", "temperature"])
    assert spans["light"] > 0.98 and spans["temperature"] > 0.98  # the mapped range (corner columns differ a little)
    assert coverage(env, ["2-4", "3-5"], ["light", "temperature"])["temperature"] < 0.3


def test_maximin_on_a_line_by_hand():
    values = {f"1-{i}": {"v": float(x)} for i, x in enumerate([0, 1, 2, 3, 10], start=1)}
    codes = [c.code for c in select_plants(values, 3)]
    # Farthest from the mean (3.2) is 10; then farthest from 10 is 0; then the one farthest from both: 3 (|3-0|=3 vs 7).
    assert codes == ["1-5", "1-1", "1-4"]
    assert [c.code for c in select_plants(values, 2, exclude=["1-5"])] == ["1-1", "1-4"]
    with pytest.raises(PhenoMVSError, match="cannot choose 9 plants from 5"):
        select_plants(values, 9)


def test_brighter_plants_grow_taller(greenhouse):
    layout, _ = greenhouse
    south, north = sc.plant_response(layout, "1-3"), sc.plant_response(layout, "4-3")
    assert south.K > north.K and south.light_fraction == pytest.approx(1.0) and north.light_fraction == 0.0
    assert sc.twin_scale(south, 7) > 1.0 > sc.twin_scale(north, 7) and sc.twin_scale(north, 1) == 1.0


def test_decorrelated_selection_counts_one_cause_once():
    # Temperature and humidity are one gradient (x), light another (y): a 5 x 5 grid of plants.
    values = {f"{r}-{c}": {"temperature": 20.0 + c, "humidity": 90.0 - 3.0 * c, "light": 1000.0 * r}
              for r in range(1, 6) for c in range(1, 6)}
    from phenomvs.growth.selection import whiten

    z = np.array([[v["temperature"], v["humidity"], v["light"]] for v in values.values()])
    white = whiten((z - z.mean(0)) / z.std(0))
    assert white.shape[1] == 2  # humidity is a linear function of temperature: one direction dropped
    assert np.allclose(np.cov(white.T, bias=True), np.eye(2))
    plain = [c.code for c in select_plants(values, 4)]
    fair = [c.code for c in select_plants(values, 4, decorrelate=True)]
    assert set(fair) == {"1-1", "1-5", "5-1", "5-5"}  # the four corners of the two causes
    # Standardised only, the x gradient counts twice: its 3rd and 4th picks trade light range for x range.
    assert plain[:2] == ["1-1", "5-5"] and set(plain[2:]) == {"1-4", "5-2"}
    # Standardised, the doubled x axis dominates: the first distance is sqrt(2 + 1) x 1.41 SD; whitened, sqrt(2) x 1.41.
    assert select_plants(values, 1)[0].distance == pytest.approx(np.sqrt(3 * 2.0))
    assert select_plants(values, 1, decorrelate=True)[0].distance == pytest.approx(np.sqrt(2 * 2.0))


def test_grid_resolution_is_capped(greenhouse):
    from phenomvs.growth.maps import MAX_CELLS

    layout, readings = greenhouse
    fine = environment_map(readings, layout, "light", resolution=1e-6)
    assert max(len(fine.x), len(fine.y)) <= MAX_CELLS + 1
    xmin, xmax, ymin, ymax = layout.extent()
    assert fine.resolution == pytest.approx(max(xmax - xmin, ymax - ymin) / MAX_CELLS)
    assert fine.as_dict()["resolution"] == fine.resolution
    asked = environment_map(readings, layout, "light", resolution=0.5)
    assert asked.resolution == 0.5 and np.allclose(np.diff(asked.x), 0.5)
