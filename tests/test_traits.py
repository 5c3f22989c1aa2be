import math

import numpy as np
import pytest

from phenomvs.traits import TRAIT_KEYS, build_result, plant_traits


def test_plant_traits_of_box():
    rng = np.random.default_rng(0)
    box = rng.uniform([0, 0, 0], [0.4, 0.2, 0.8], (20000, 3))
    corners = np.array(np.meshgrid([0, 0.4], [0, 0.2], [0, 0.8])).reshape(3, -1).T
    traits = plant_traits(np.vstack([box, corners]) + [3.0, 1.0, 0.0])
    assert traits["plant_height"] == pytest.approx(0.8)
    assert traits["plant_width"] == pytest.approx(0.4)
    assert traits["plant_depth"] == pytest.approx(0.2)
    assert traits["canopy_area"] == pytest.approx(0.08)
    assert traits["primary_ratio"] == pytest.approx(2.0)
    assert traits["secondary_ratio"] == pytest.approx(4.0)
    assert traits["plant_volume"] == pytest.approx(0.064)
    assert traits["bbox_volume"] == pytest.approx(0.064)


def test_height_from_ground_or_from_lowest_point():
    points = np.array([[0, 0, 0.1], [0.1, 0, 0.5], [0, 0.1, 0.3], [0.1, 0.1, 0.2]])
    assert plant_traits(points, ground_found=True)["plant_height"] == pytest.approx(0.5)
    assert plant_traits(points, ground_found=False)["plant_height"] == pytest.approx(0.4)


def test_ratios_none_for_zero_width():
    traits = plant_traits(np.array([[0, 0, 0.0], [0, 0, 1.0]]))
    assert traits["plant_width"] == 0 and traits["primary_ratio"] is None


def test_build_result_has_every_key_and_warns_for_missing():
    result = build_result({"plant_height": 0.5, "plant_width": math.nan}, ground=None, points=10)
    assert result["schema"] == "phenomvs.traits/1" and result["units"] == "SI"
    assert set(TRAIT_KEYS) <= set(result)
    assert result["plant_height"] == 0.5
    assert result["plant_width"] is None
    warnings = result["quality"]["warnings"]
    assert any(w.startswith("plant_width: could not be computed") for w in warnings)
    assert any(w.startswith("stem_length: needs the main-stem skeleton") for w in warnings)
    assert not any(w.startswith("plant_height") for w in warnings)
    assert list(result)[-1] == "quality"
