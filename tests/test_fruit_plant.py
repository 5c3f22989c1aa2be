"""Fruits on a whole plant (visible side only) and the real partial fruit clouds."""

import numpy as np
import pytest

from phenomvs.cloud.components import connected_pieces
from phenomvs.cloud.filters import neighbour_distance, statistical_outlier_mask
from phenomvs.cloud.io import read_cloud
from phenomvs.fruit import fruits_on_plant
from phenomvs.fruit.plant import sphere_inliers
from phenomvs.labels import INSTANCE_FIELD, LABEL_FIELD, Organ
from phenomvs.settings import data_dir
from phenomvs.synth import make_twin


@pytest.fixture(scope="module")
def fruiting_twin():
    return make_twin(7, 0, 120_000)


def test_fruits_on_twin_plant(fruiting_twin):
    cloud = fruiting_twin.cloud_in_model_frame()  # gravity frame: z up
    found = fruits_on_plant(cloud.points, cloud.fields[LABEL_FIELD], cloud.fields[INSTANCE_FIELD])
    truth = {fruit["id"]: fruit for fruit in fruiting_twin.truth["fruits"]}
    measured = [f for f in found if f["transverse_diameter"] is not None and f["points"] >= 150]
    assert len(measured) >= 5 and all(f["partial"] for f in found)
    td = [abs(f["transverse_diameter"] / truth[f["id"]]["transverse_diameter"] - 1) for f in measured]
    vd = [abs(f["vertical_diameter"] / truth[f["id"]]["vertical_diameter"] - 1) for f in measured]
    # One side seen, 1 mm MVS noise, fruit hanging a little askew: a few per cent.
    assert np.mean(td) < 0.04 and max(td) < 0.08
    assert np.mean(vd) < 0.10


def test_fruits_on_plant_nulls_and_leaks():
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(400, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    cap = direction[direction[:, 0] > -0.2] * 0.025 + [0.1, 0.0, 0.5]  # one side of a 50 mm fruit
    leak = np.column_stack([np.linspace(0.13, 0.2, 40), np.zeros(40), np.full(40, 0.5)])  # a pedicel-like leak
    tiny = rng.normal(0, 0.003, (5, 3)) + [0.3, 0.0, 0.5]
    points = np.vstack([cap, leak, tiny])
    labels = np.full(len(points), int(Organ.FRUIT))
    instances = np.concatenate([np.ones(len(cap) + len(leak), int), np.full(5, 2)])
    found = {f["id"]: f for f in fruits_on_plant(points, labels, instances)}
    assert found[1]["transverse_diameter"] == pytest.approx(0.05, rel=0.03)
    assert found[1]["vertical_diameter"] == pytest.approx(0.05, rel=0.03)
    assert found[1]["inliers"] <= len(cap) + 3
    assert found[2]["transverse_diameter"] is None and "points" in found[2]["reason"]
    with pytest.raises(ValueError):
        fruits_on_plant(points, labels[:-1], instances)
    assert sphere_inliers(cap).all()


@pytest.mark.realdata
def test_real_partial_fruit_clouds_give_tomato_sizes():
    root = data_dir() / "tomato_organ_clouds"
    if not root.exists():
        pytest.skip(f"data set 'tomato_organ_clouds' not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    paths = sorted(p for p in root.glob("*/*_fruit_*_pc.pcd") if "_plant_" not in p.name)
    assert paths, "no fruit clouds in tomato_organ_clouds"
    diameters = []
    for path in paths:
        cloud = read_cloud(path)
        points = cloud.points[cloud.finite_mask()]
        if len(points) < 200:
            continue
        points = points[statistical_outlier_mask(points, 16, 2.0)]
        # A cloud can hold a cluster of fruits: its connected pieces are the instances.
        piece, _ = connected_pieces(points, 1.5 * neighbour_distance(points, 4, 90.0))
        found = fruits_on_plant(points, np.full(len(points), int(Organ.FRUIT)), piece + 1, min_points=100)
        for fruit in found:
            if fruit["transverse_diameter"] is not None:
                assert fruit["partial"]
                diameters.append((fruit["transverse_diameter"], fruit["vertical_diameter"]))
    diameters = np.array(diameters)
    assert len(diameters) >= 10
    # Greenhouse tomatoes: cherry to beefsteak, 15-120 mm; most of a truss 40-90 mm.
    assert diameters.min() > 0.012 and diameters.max() < 0.13
    assert 0.035 < np.median(diameters[:, 0]) < 0.1
    assert np.all((diameters[:, 1] / diameters[:, 0] > 0.5) & (diameters[:, 1] / diameters[:, 0] < 2.0))


def test_measure_plant_reports_each_fruit_it_segments():
    """The whole pipeline, no hints: the result's fruits are its fruit instances, with true-sized diameters."""
    from phenomvs.pipeline import MeasureOptions, measure_plant

    twin = make_twin(stage=7, seed=0, n_points=150_000)
    result = measure_plant(twin.cloud, MeasureOptions()).result
    fruits = result["fruits"]
    assert len(fruits) == result["fruit_count"] > 0
    assert all(f["partial"] for f in fruits)
    measured = np.median([f["transverse_diameter"] for f in fruits if f["transverse_diameter"] is not None])
    true = np.median([f["transverse_diameter"] for f in twin.truth["fruits"]])
    assert measured == pytest.approx(true, rel=0.15)
