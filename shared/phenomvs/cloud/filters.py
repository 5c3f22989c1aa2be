"""Cleaning and thinning of point clouds: non-finite points, outliers, downsampling."""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import PhenoMVSError

#: Largest extent (m) of the bulk of a cloud that can hold one plant and its pot.
MAX_SCENE_EXTENT = 20.0


def drop_non_finite(cloud: PointCloud) -> tuple[PointCloud, int]:
    """The cloud without points having a NaN or infinite coordinate, and how many went."""
    finite = cloud.finite_mask()
    dropped = int(len(cloud) - finite.sum())
    return (cloud if dropped == 0 else cloud.select(finite)), dropped


def bulk_extent(points: np.ndarray) -> np.ndarray:
    """Extent (3,) in metres of the middle 99 % of the points along each axis."""
    low, high = np.percentile(points, [0.5, 99.5], axis=0)
    return high - low


def drop_far_points(cloud: PointCloud, factor: float = 10.0, floor: float = 5.0) -> tuple[PointCloud, int]:
    """The cloud without gross outliers, and how many went.

    A point is gross when it lies further from the median point than
    ``factor`` times the bulk's extent (and at least ``floor`` metres):
    a stray depth of kilometres, which would make every grid huge.
    """
    if len(cloud) == 0:
        return cloud, 0
    reach = max(floor, factor * float(bulk_extent(cloud.points).max()))
    near = np.abs(cloud.points - np.median(cloud.points, axis=0)).max(axis=1) <= reach
    dropped = int(len(cloud) - near.sum())
    return (cloud if dropped == 0 else cloud.select(near)), dropped


def check_metric(cloud: PointCloud) -> None:
    """Raise :class:`PhenoMVSError` when the cloud cannot be one plant in metres.

    A cloud in millimetres (or a whole greenhouse) spans tens of metres or
    more; the stages' tolerances are in metres and would be meaningless.
    """
    extent = float(bulk_extent(cloud.points).max()) if len(cloud) else 0.0
    if extent > MAX_SCENE_EXTENT:
        raise PhenoMVSError(
            f"the cloud spans {extent:.4g} units (99 % of its points); PhenoMVS expects one plant in metres "
            f"(under {MAX_SCENE_EXTENT:g} m): scale it to metres (a cloud in mm: divide by 1000) or crop it")


def voxel_downsample_indices(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Indices of one representative point per occupied voxel.

    The representative is the point nearest its voxel's centroid, so that
    the result is a subset of the input and per-point fields carry over.

    Parameters
    ----------
    points : (N, 3) float, metres
    voxel_size : edge of the cubic voxel, metres (> 0)

    Returns
    -------
    (M,) int64 indices into ``points``, M <= N, sorted.
    """
    if voxel_size <= 0:
        raise ValueError("voxel_size must be positive")
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    voxel_of_point, counts = _voxel_ids(points, voxel_size)
    centroids = np.column_stack(
        [np.bincount(voxel_of_point, weights=points[:, axis], minlength=len(counts)) for axis in range(3)]
    ) / counts[:, None]
    distance = np.linalg.norm(points - centroids[voxel_of_point], axis=1)
    # Sort by (voxel, distance) and keep the first point of each voxel.
    order = np.lexsort((distance, voxel_of_point))
    first = np.ones(len(order), dtype=bool)
    first[1:] = voxel_of_point[order[1:]] != voxel_of_point[order[:-1]]
    return np.sort(order[first])


def voxel_keys(points: np.ndarray, voxel_size: float, origin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integer voxel coordinates (N, 3) of each point and the grid's shape (3,).

    ``origin`` defaults to the points' minimum corner, so keys start at 0.
    """
    origin = points.min(axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
    span = (points.max(axis=0) - origin) / voxel_size + 1
    if np.prod(span) >= 2.0**60:  # linear voxel ids would overflow int64
        raise ValueError(f"the points span {np.ptp(points, axis=0).max():.3g} m: too far for voxels of {voxel_size:.3g} m")
    keys = np.floor((points - origin) / voxel_size).astype(np.int64)
    return keys, keys.max(axis=0) + 1


def _voxel_ids(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Dense voxel id (N,) of each point, 0..M-1, and the point count (M,) of each voxel."""
    keys, shape = voxel_keys(points, voxel_size)
    linear = np.ravel_multi_index(keys.T, shape)  # one int64 per point: far faster to sort than rows
    _, voxel_of_point, counts = np.unique(linear, return_inverse=True, return_counts=True)
    return voxel_of_point.reshape(-1), counts


def thin_indices(points: np.ndarray, max_points: int, voxel: float | None = None, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``max_points`` points spread evenly over the cloud.

    One point per voxel, the voxel grown by 25 % until they fit, starting at
    ``voxel`` (default: a 400th of the cloud's largest extent). A cloud of
    more than 8 x ``max_points`` is first subsampled at random, since
    thinning millions of points again and again is slow.
    """
    points = np.asarray(points, dtype=np.float64)
    index = np.arange(len(points))
    if len(points) > 8 * max_points:
        index = np.sort(np.random.default_rng(seed).choice(len(points), 8 * max_points, replace=False))
    if len(index) <= max_points and voxel is None:
        return index
    subset = points[index]
    voxel = voxel or max(float(np.ptp(subset, axis=0).max()) / 400.0, 1e-6)
    thinned = voxel_downsample_indices(subset, voxel)
    while len(thinned) > max_points:
        voxel *= 1.25
        thinned = voxel_downsample_indices(subset, voxel)
    return index[thinned]


def voxel_downsample(cloud: PointCloud, voxel_size: float) -> PointCloud:
    """One point per voxel of ``voxel_size`` metres (a subset of the input)."""
    return cloud.select(voxel_downsample_indices(cloud.points, voxel_size))


def octree_downsample(cloud: PointCloud, depth: int) -> PointCloud:
    """One point per leaf of an octree of ``depth`` levels over the cloud's bounding cube.

    The paper's octree downsampling: the voxel edge is the longest side of
    the bounding box divided by ``2 ** depth``.
    """
    if not 1 <= depth <= 21:
        raise ValueError("octree depth must be between 1 and 21")
    extent = float(np.ptp(cloud.points, axis=0).max()) if len(cloud) else 0.0
    if extent == 0.0:
        return cloud
    # A hair over extent / 2**depth, so that the points on the far faces stay in the last cells.
    return voxel_downsample(cloud, extent / 2**depth * (1.0 + 1e-9))


def statistical_outlier_mask(points: np.ndarray, k: int = 16, std_ratio: float = 3.0) -> np.ndarray:
    """Inlier mask (N,) of the statistical outlier filter.

    A point is an outlier when its mean distance to its ``k`` nearest
    neighbours exceeds the mean of that statistic over the cloud by more than
    ``std_ratio`` standard deviations.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) <= k:
        return np.ones(len(points), dtype=bool)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, kept = pcd.remove_statistical_outlier(nb_neighbors=k, std_ratio=std_ratio)
    mask = np.zeros(len(points), dtype=bool)
    mask[np.asarray(kept, dtype=np.int64)] = True
    return mask


def remove_statistical_outliers(cloud: PointCloud, k: int = 16, std_ratio: float = 3.0) -> PointCloud:
    """The cloud without statistical outliers (see :func:`statistical_outlier_mask`)."""
    return cloud.select(statistical_outlier_mask(cloud.points, k, std_ratio))


def neighbour_distances(points: np.ndarray, k: int, sample: int = 10_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Distances from a random sample of points to their ``k`` nearest neighbours.

    Returns ``(probe, distance)``: the indices (M,) of the sampled points and
    their distances (M, k) to the 1st ... ``k``-th neighbour, metres. One
    KD-tree serves every statistic of spacing a caller needs.
    """
    points = np.asarray(points, dtype=np.float64)
    k = min(k, len(points) - 1)
    if k < 1:
        return np.zeros(0, dtype=np.int64), np.zeros((0, max(k, 0)))
    rng = np.random.default_rng(seed)
    probe = np.arange(len(points)) if len(points) <= sample else np.sort(rng.choice(len(points), sample, replace=False))
    distance, _ = cKDTree(points).query(points[probe], k=k + 1)
    return probe, distance[:, 1:]


def median_spacing(points: np.ndarray, sample: int = 20_000, seed: int = 0) -> float:
    """Median distance (m) from a point to its nearest neighbour, on a random sample."""
    _, distance = neighbour_distances(points, 1, sample, seed)
    return float(np.median(distance[:, 0])) if len(distance) else 0.0


def neighbour_distance(points: np.ndarray, k: int = 4, percentile: float = 90.0, sample: int = 10_000, seed: int = 0) -> float:
    """A percentile (m) of the distance from a point to its ``k``-th nearest neighbour.

    It is the scale at which nearly every point has a few neighbours: the gap
    a connectivity test must bridge, whether the cloud is dense multi-view
    stereo or a sparse scan.
    """
    _, distance = neighbour_distances(points, k, sample, seed)
    return float(np.percentile(distance[:, -1], percentile)) if len(distance) and distance.shape[1] == k else 0.0
