"""The table a picked fruit lies on: its plane (RANSAC), the side the fruit is on, its noise.

A capture of a fruit on a table is mostly table; the table is the plane with most points, and it
must reach well beyond the object on it (else the "plane" is a flat patch of the object itself).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenomvs.cloud.filters import bulk_extent, median_spacing
from phenomvs.cloud.ground import fit_plane_ransac, fit_plane_robust
from phenomvs.errors import EmptyCloudError, PhenoMVSError

#: Largest extent (m) of a capture of one fruit on a table; a cloud in mm spans hundreds of units.
MAX_CAPTURE_EXTENT = 3.0
#: Smallest extent (m): a cloud in km or a single fruit cut to a few mm cannot be measured.
MIN_CAPTURE_EXTENT = 0.01
#: Fewest finite points a capture needs.
MIN_CAPTURE_POINTS = 500
#: Least share of the points on the table plane for it to count as a table.
MIN_TABLE_SHARE = 0.12


@dataclass(frozen=True)
class TablePlane:
    """The table: points ``p`` with ``p @ normal + offset = 0``; ``normal`` (3,) points to the fruit's side.

    ``sigma`` is the robust spread (m) of the table points about the plane, ``threshold`` the
    distance (m) within which a point counts as table, ``inliers`` (N,) the table points.
    """

    normal: np.ndarray
    offset: float
    sigma: float
    threshold: float
    inliers: np.ndarray

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height (N,) of points above the table, m."""
        return np.asarray(points) @ self.normal + self.offset

    def frame(self, origin_xy_of: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) rigid transform into a table frame: ``z`` along the normal, the table at ``z = 0``,
        the origin below the centroid of ``origin_xy_of`` (points (N, 3), default: the table's)."""
        normal = self.normal / np.linalg.norm(self.normal)
        helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
        x_axis = np.cross(helper, normal)
        x_axis /= np.linalg.norm(x_axis)
        y_axis = np.cross(normal, x_axis)
        rotation = np.stack([x_axis, y_axis, normal])
        centre = np.zeros(3) if origin_xy_of is None else np.asarray(origin_xy_of).mean(axis=0)
        foot = centre - (centre @ normal + self.offset) * normal
        transform = np.eye(4)
        transform[:3, :3] = rotation
        transform[:3, 3] = -rotation @ foot
        return transform


def check_capture(points: np.ndarray, name: str = "cloud") -> None:
    """Raise :class:`PhenoMVSError` when ``points`` (N, 3) cannot be one fruit on a table in metres."""
    if len(points) < MIN_CAPTURE_POINTS:
        raise EmptyCloudError(f"{name} has {len(points)} finite points; a fruit capture needs at least "
                              f"{MIN_CAPTURE_POINTS} (the fruit and the table around it)")
    extent = float(bulk_extent(points).max())
    if extent > MAX_CAPTURE_EXTENT:
        raise PhenoMVSError(f"{name} spans {extent:.4g} units; a fruit on a table spans 0.05-1 m: the cloud is not "
                            f"in metres (in mm: divide by 1000)")
    if extent < MIN_CAPTURE_EXTENT:
        raise PhenoMVSError(f"{name} spans only {extent:.3g} units; a fruit on a table spans 0.05-1 m: the cloud is "
                            f"not in metres or holds no table")


def find_table(points: np.ndarray, seed: int = 0, name: str = "cloud") -> TablePlane:
    """The table plane of a fruit capture (points (N, 3), metres).

    RANSAC with a tolerance from the point spacing, a robust least-squares refit, then a tolerance
    from the table's own noise (3.5 robust sigmas). The normal is turned to the side where the
    points off the table lie (the fruit). Raises :class:`PhenoMVSError`, each cause with its own
    message, when the largest plane is too small a share of the points, when nothing stands off
    it, or when it does not reach beyond the object on it.
    """
    check_capture(points, name)
    rng = np.random.default_rng(seed)
    spacing = median_spacing(points)
    first = max(1.5 * spacing, 0.002 * float(bulk_extent(points).max()))
    normal, offset, inliers = fit_plane_ransac(points, first, iterations=600, rng=rng)
    normal, offset = fit_plane_robust(points[inliers])
    distance = points @ normal + offset
    near = np.abs(distance) < first
    sigma = float(1.4826 * np.median(np.abs(distance[near]))) if near.any() else first
    threshold = max(3.5 * sigma, 0.5 * spacing)
    inliers = np.abs(distance) < threshold
    share = float(inliers.mean())
    above = distance > 4 * threshold
    below = distance < -4 * threshold
    if above.sum() < below.sum():
        normal, offset, distance = -normal, -offset, -distance
        above, below = below, above
    if share < MIN_TABLE_SHARE:
        raise PhenoMVSError(f"{name}: no table plane found (the largest plane holds {100 * share:.0f} % of the "
                            f"points, at least {100 * MIN_TABLE_SHARE:.0f} % needed): capture the fruit lying on a "
                            f"flat table with the table around it in view")
    if not above.any():
        # A table was found; the capture's fault is that nothing lies on it.
        raise PhenoMVSError(f"{name}: nothing stands on the table (the table plane holds {100 * share:.0f} % of "
                            f"the points and none lies more than {1000 * 4 * threshold:.1f} mm off it): capture "
                            f"the fruit lying on the table")
    table_reach = _in_plane_extent(points[inliers], normal)
    object_reach = _in_plane_extent(points[above], normal)
    if table_reach < 1.3 * object_reach:
        raise PhenoMVSError(f"{name}: no table plane found (the largest plane, {1000 * table_reach:.0f} mm across, "
                            f"is not larger than the object on it, {1000 * object_reach:.0f} mm): capture the fruit "
                            f"lying on a flat table with the table around it in view")
    return TablePlane(normal=normal, offset=float(offset), sigma=sigma, threshold=float(threshold), inliers=inliers)


def _in_plane_extent(points: np.ndarray, normal: np.ndarray) -> float:
    """Largest extent (m) of the middle 98 % of points projected on the plane of ``normal``."""
    if len(points) < 3:
        return 0.0
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(helper, normal)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    uv = points @ np.column_stack([u, v])
    low, high = np.percentile(uv, [1, 99], axis=0)
    return float(np.max(high - low))
