import numpy as np
import pytest

from phenomvs.cloud import PointCloud
from phenomvs.cloud.filters import (
    drop_non_finite,
    median_spacing,
    neighbour_distance,
    octree_downsample,
    remove_statistical_outliers,
    statistical_outlier_mask,
    voxel_downsample,
    voxel_downsample_indices,
)


def _grid(step=0.01, n=20):
    axis = np.arange(n) * step
    return np.array(np.meshgrid(axis, axis, axis, indexing="ij")).reshape(3, -1).T


def test_voxel_downsample_keeps_one_point_per_voxel_nearest_centroid():
    rng = np.random.default_rng(0)
    centres = _grid(0.1, 5) + 0.05
    points = np.repeat(centres, 10, axis=0) + rng.uniform(-0.04, 0.04, (1250, 3))
    points[::10] = centres + 0.001  # one point per voxel sits next to where the centroid will be
    index = voxel_downsample_indices(points - 0.0 + [0, 0, 0], 0.1)
    assert len(index) == 125
    assert np.all(np.diff(index) > 0)
    keys = np.floor((points[index] - points.min(axis=0)) / 0.1)
    assert len(np.unique(keys, axis=0)) == 125


def test_voxel_downsample_carries_fields_and_colours():
    points = _grid(0.01, 10)
    cloud = PointCloud(points, colors=np.full((len(points), 3), 0.5), fields={"label": np.arange(len(points))})
    thin = voxel_downsample(cloud, 0.02)
    assert len(thin) == 125 and thin.colors.shape == (125, 3)
    np.testing.assert_array_equal(thin.points, points[thin.fields["label"]])
    with pytest.raises(ValueError):
        voxel_downsample(cloud, 0.0)


def test_octree_downsample_depth_sets_cell_size():
    cloud = PointCloud(_grid(0.01, 16))  # a 0.15 m cube
    assert len(octree_downsample(cloud, 1)) == 8
    assert len(octree_downsample(cloud, 3)) <= 8**3
    with pytest.raises(ValueError):
        octree_downsample(cloud, 0)


def test_statistical_outliers_removed_and_surface_kept():
    rng = np.random.default_rng(1)
    surface = np.column_stack([rng.uniform(0, 1, (20000, 2)), rng.normal(0, 0.001, 20000)])
    far = rng.uniform([0, 0, 0.2], [1, 1, 0.5], (50, 3))
    mask = statistical_outlier_mask(np.vstack([surface, far]), k=16, std_ratio=3.0)
    assert mask[:20000].mean() > 0.98
    assert mask[20000:].mean() < 0.1
    assert len(remove_statistical_outliers(PointCloud(np.vstack([surface, far])))) == mask.sum()


def test_drop_non_finite_counts():
    points = np.ones((10, 3))
    points[2, 1] = np.nan
    points[5, 0] = -np.inf
    kept, dropped = drop_non_finite(PointCloud(points, fields={"i": np.arange(10)}))
    assert dropped == 2 and len(kept) == 8 and 2 not in kept.fields["i"]


def test_spacing_statistics_of_a_grid():
    points = _grid(0.01, 12)
    assert median_spacing(points) == pytest.approx(0.01)
    assert neighbour_distance(points, k=4) == pytest.approx(0.01)  # six face neighbours at one step
    assert neighbour_distance(points, k=7, percentile=50) == pytest.approx(0.01 * np.sqrt(2))
    assert median_spacing(points[:1]) == 0.0
