"""measure_plant end to end on primitive scenes: any pose, hints, labels, bad input."""

import numpy as np
import pytest

from phenomvs.cloud import PointCloud
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.geometry import min_area_rectangle
from phenomvs.pipeline import STAGES, MeasureOptions, measure_plant
from phenomvs.traits import TRAIT_KEYS
from scenes import apply, potted_plant, random_pose


def _true_traits():
    """Height, width and depth of the scene's plant from its noise-free points (the rectangle of a
    cross of leaves is not axis-aligned, so it is computed, not guessed)."""
    points, _, labels = potted_plant(seed=0, noise=0.0, density=4.0)
    rect = min_area_rectangle(points[labels > 0, :2])
    return {"plant_height": 0.5, "plant_width": rect.width, "plant_depth": rect.depth}


TRUE = _true_traits()


def _scene_cloud(seed, pose=True, **kwargs):
    points, colors, labels = potted_plant(seed=seed, **kwargs)
    transform = random_pose(seed) if pose else np.eye(4)
    return PointCloud(apply(transform, points), colors=colors, fields={"label": labels}), transform


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_traits_in_random_pose(seed):
    cloud, _ = _scene_cloud(seed)
    m = measure_plant(cloud)
    for key, value in TRUE.items():
        assert m.result[key] == pytest.approx(value, rel=0.02), key
    assert m.result["ground"] is not None
    assert set(TRAIT_KEYS) <= set(m.result)
    assert list(m.timings) == list(STAGES)
    # the aligned plant stands on z = 0 and transform maps input to that frame
    np.testing.assert_allclose(m.plant.points, apply(m.transform, cloud.points[_plant_index(cloud, m)]), atol=1e-9)


def _plant_index(cloud, m):
    aligned = apply(m.transform, cloud.points)
    tree_index = {tuple(np.round(p, 9)) for p in m.plant.points}
    return np.array([tuple(np.round(p, 9)) in tree_index for p in aligned])


def test_up_hint_gives_same_traits():
    cloud, pose = _scene_cloud(4)
    auto = measure_plant(cloud).result
    hinted = measure_plant(cloud, MeasureOptions(up=tuple(pose[:3, :3] @ [0, 0, 1]))).result
    for key in TRUE:
        assert hinted[key] == pytest.approx(auto[key], rel=1e-3)


def test_labels_replace_isolation():
    cloud, _ = _scene_cloud(5)
    m = measure_plant(cloud, MeasureOptions(labels_field="label"))
    assert m.isolation is None
    assert m.result["quality"]["points"] == int((cloud.fields["label"] > 0).sum())
    assert m.result["plant_height"] == pytest.approx(0.5, rel=0.02)


def test_unknown_label_field_is_a_clear_error():
    cloud, _ = _scene_cloud(5)
    with pytest.raises(PhenoMVSError, match="no per-point field 'organ'.*label"):
        measure_plant(cloud, MeasureOptions(labels_field="organ"))


def test_no_ground_measures_from_lowest_point_and_warns():
    points, _, labels = potted_plant(seed=6)
    cloud = PointCloud(points[labels > 0] + [0, 0, 2.0])
    m = measure_plant(cloud)
    assert m.result["ground"] is None
    assert m.result["plant_height"] == pytest.approx(0.5, rel=0.02)
    assert m.plant.points[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert any("no ground plane found" in w for w in m.result["quality"]["warnings"])


def test_nan_points_dropped_with_warning():
    cloud, _ = _scene_cloud(7)
    cloud.points[::100] = np.nan
    cloud.points[1::100, 0] = np.inf
    m = measure_plant(cloud)
    dropped = 2 * len(range(0, len(cloud), 100))
    assert m.result["quality"]["non_finite_points"] == pytest.approx(dropped, abs=2)
    assert any("NaN or infinite" in w for w in m.result["quality"]["warnings"])
    assert m.result["plant_height"] == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize("n", [0, 5])
def test_too_few_points(n):
    with pytest.raises(EmptyCloudError, match="at least 10"):
        measure_plant(PointCloud(np.random.default_rng(0).normal(size=(n, 3))))


def test_ground_only_has_no_plant():
    points, colors, labels = potted_plant(seed=8, with_pot=False, with_rim=False)
    with pytest.raises(PhenoMVSError, match="no plant found"):
        measure_plant(PointCloud(points[labels == 0], colors=colors[labels == 0]), MeasureOptions(up=(0, 0, 1)))


def test_progress_callback_sees_every_stage():
    cloud, _ = _scene_cloud(9)
    seen = []
    measure_plant(cloud, progress=lambda stage, done: seen.append((stage, done)))
    assert [s for s, _ in seen] == list(STAGES)
    assert seen[-1][1] == 1.0


def test_millimetre_cloud_is_refused_with_advice():
    cloud, _ = _scene_cloud(12)
    with pytest.raises(PhenoMVSError, match="expects one plant in metres.*divide by 1000"):
        measure_plant(PointCloud(cloud.points * 1000.0))


def test_gross_outlier_dropped_with_warning():
    cloud, _ = _scene_cloud(13)
    points = np.vstack([cloud.points, [[1e4, 1e4, 1e4]]])
    m = measure_plant(PointCloud(points))
    assert any("far from the rest" in w for w in m.result["quality"]["warnings"])
    assert m.result["plant_height"] == pytest.approx(TRUE["plant_height"], rel=0.02)


@pytest.mark.parametrize("shape", ["line", "point"])
def test_degenerate_clouds_give_a_clear_result_not_a_crash(shape):
    rng = np.random.default_rng(0)
    points = np.zeros((100, 3)) if shape == "point" else np.outer(rng.uniform(0, 1, 100), [0.1, 0.2, 0.9])
    m = measure_plant(PointCloud(points))
    assert m.result["ground"] is None
    assert m.result["plant_volume"] is None
    assert any(w.startswith("plant_volume: the plant's points are flat") for w in m.result["quality"]["warnings"])


def test_all_background_labels_say_so():
    cloud, _ = _scene_cloud(14)
    cloud.fields["label"][:] = 0
    with pytest.raises(PhenoMVSError, match="field 'label' marks 0 plant points"):
        measure_plant(cloud, MeasureOptions(labels_field="label"))


@pytest.mark.slow
def test_organ_traits_end_to_end_on_a_twin():
    """The whole pipeline, segmentation included, on one mid-season twin in a random pose."""
    from phenomvs.synth import make_twin

    twin = make_twin(4, seed=21, n_points=150_000)
    m = measure_plant(twin.cloud)
    truth, result = twin.truth, m.result
    assert list(m.timings) == list(STAGES)
    assert abs(result["node_number"] - truth["node_number"]) <= 1
    assert result["leaf_number"] == len(result["leaves"])
    assert result["stem_length"] == pytest.approx(truth["stem_length"], rel=0.05)
    assert result["total_leaf_area"] == pytest.approx(truth["total_leaf_area"], rel=0.15)
    assert len(result["internode_lengths"]) == result["node_number"] - 1
    assert set(np.unique(m.plant.fields["label"])) <= {1, 2, 3, 5}
    # nodes lie on the plant, bottom up
    assert np.all(np.diff(m.stem.nodes[:, 2]) > 0)


def test_organs_can_be_skipped():
    cloud, _ = _scene_cloud(15)
    m = measure_plant(cloud, MeasureOptions(organs=False))
    assert m.stem is None and m.result["node_number"] is None
    assert "instance" not in m.plant.fields  # not segmented (the scene carries its own "label")


def test_user_labels_without_instances_get_instances():
    cloud, _ = _scene_cloud(16)  # labels: 0 ground/pot, 1 stem, 2 leaf (four plates), no instance field
    m = measure_plant(cloud, MeasureOptions(labels_field="label"))
    leaf = m.plant.fields["label"] == 2
    assert sorted(np.unique(m.plant.fields["instance"][leaf])) == [1, 2, 3, 4]
    assert m.result["leaf_number"] == 4 and m.result["node_number"] == 4
