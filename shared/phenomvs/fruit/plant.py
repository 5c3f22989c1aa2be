"""Fruits on a whole plant: each fruit instance's diameters from the side the cameras saw."""

from __future__ import annotations

import numpy as np

from phenomvs.fruit.shape import fit_sphere, fit_spheroid, fit_vertical_ellipsoid, hull_volume
from phenomvs.labels import Organ

#: Fewest points a fruit instance needs for a fit.
MIN_FRUIT_POINTS = 30


def sphere_inliers(points: np.ndarray, *, tolerance: float | None = None, radius_range=(0.006, 0.06),
                   iterations: int = 300, seed: int = 0) -> np.ndarray:
    """Mask (N,) of the points on the best sphere of a plausible fruit radius (RANSAC over point quadruples).

    A fruit instance from a segmentation, or a depth camera's view of a fruit, carries leaks
    (a leaf edge, a pedicel, flying pixels between fruit and background); the fruit is the largest
    set of points on one sphere. ``tolerance`` (m) defaults to twice the median spacing, within
    1.5-4 mm (a depth camera's noise; a leak further off the sphere is not fruit). ``radius_range``
    (m) bounds the spheres tried.
    """
    from phenomvs.cloud.filters import median_spacing

    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 8:
        return np.ones(n, dtype=bool)
    if tolerance is None:
        tolerance = float(np.clip(2.0 * median_spacing(points), 0.0015, 0.004))
    rng = np.random.default_rng(seed)
    best, best_count = np.ones(n, dtype=bool), 0
    for _ in range(iterations):
        sample = points[rng.choice(n, 4, replace=False)]
        try:
            centre, radius = fit_sphere(sample)
        except np.linalg.LinAlgError:
            continue
        if not (radius_range[0] <= radius <= radius_range[1]):
            continue
        inliers = np.abs(np.linalg.norm(points - centre, axis=1) - radius) < tolerance
        count = int(inliers.sum())
        if count > best_count:
            best, best_count = inliers, count
    if best_count >= 8:  # refit on the inliers, then take the inliers of the refit
        centre, radius = fit_sphere(points[best])
        refined = np.abs(np.linalg.norm(points - centre, axis=1) - radius) < tolerance
        if refined.sum() >= best_count:
            best = refined
    return best


def fruits_on_plant(points: np.ndarray, labels: np.ndarray, instances: np.ndarray, *,
                    min_points: int = MIN_FRUIT_POINTS) -> list[dict]:
    """Diameters of each fruit instance of a segmented plant, from its visible side.

    Parameters
    ----------
    points : (N, 3) m, gravity frame (``z`` up): a hanging fruit's axis is taken as vertical
    labels : (N,) organ classes (:class:`phenomvs.labels.Organ`; fruit = 3)
    instances : (N,) instance ids (0 = none); the fruit points of one id are one fruit

    Returns
    -------
    list of dict, one per fruit instance (by id): ``id``, ``vertical_diameter``,
    ``transverse_diameter``, ``fruit_shape_index`` (m, m, 1), ``center`` (3,), ``points``,
    ``method`` (``"spheroid"`` fit with a vertical axis, or ``"sphere"`` when the spheroid is
    implausible), ``inliers`` (points on the fruit's sphere, :func:`sphere_inliers`, the rest
    being leaks of the segmentation), ``partial: True`` (one side seen), and ``reason`` with nulls
    when too few points.
    The spheroid is fitted to the visible cap, so the far side, which no camera saw, is taken
    to mirror it; the fit is not allowed to grow beyond twice the visible extent.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels).reshape(-1)
    instances = np.asarray(instances).reshape(-1)
    if not (len(points) == len(labels) == len(instances)):
        raise ValueError("points, labels and instances must have one row per point")
    fruit = labels == Organ.FRUIT
    results = []
    for fruit_id in np.unique(instances[fruit & (instances > 0)]):
        own = points[fruit & (instances == fruit_id)]
        own = own[np.isfinite(own).all(axis=1)]
        results.append(_one_fruit(int(fruit_id), own, min_points))
    return results


def _one_fruit(fruit_id: int, own: np.ndarray, min_points: int) -> dict:
    entry: dict = {"id": fruit_id, "points": int(len(own)), "partial": True}
    if len(own) < min_points:
        entry.update(vertical_diameter=None, transverse_diameter=None, fruit_shape_index=None, center=None,
                     method=None, reason=f"only {len(own)} points (at least {min_points} needed for a fit)")
        return entry
    on_fruit = sphere_inliers(own)
    entry["inliers"] = int(on_fruit.sum())
    if on_fruit.sum() >= min_points:
        own = own[on_fruit]
    extent = float(np.max(np.ptp(own, axis=0)))
    method = "spheroid"
    fit = fit_spheroid(own)
    if fit is not None:
        ellipsoid = fit_vertical_ellipsoid(own)
        transverse, vertical, center = fit["transverse"], fit["vertical"], np.array(fit["center"])
        # An oval cross-section: the ellipsoid's larger transverse axis, when it agrees with the spheroid.
        if ellipsoid is not None and abs(ellipsoid["axes"][2] - vertical) < 0.15 * vertical:
            transverse = max(transverse, min(ellipsoid["axes"][0], 1.15 * transverse))
    if fit is None or not _plausible(transverse, vertical, extent):
        centre, radius = fit_sphere(own)
        method, transverse, vertical, center = "sphere", 2 * radius, 2 * radius, centre
        if not _plausible(transverse, vertical, extent):
            entry.update(vertical_diameter=None, transverse_diameter=None, fruit_shape_index=None,
                         center=[float(v) for v in own.mean(axis=0)], method=None,
                         reason="the visible points fit no fruit shape (too flat or too scattered)")
            return entry
    entry.update(vertical_diameter=float(vertical), transverse_diameter=float(transverse),
                 fruit_shape_index=float(vertical / transverse), center=[float(v) for v in center], method=method,
                 visible_hull_volume=hull_volume(own))
    return entry


def _plausible(transverse: float, vertical: float, extent: float) -> bool:
    """A fitted fruit no more than twice the extent seen, with a shape index a tomato can have."""
    if not (np.isfinite(transverse) and np.isfinite(vertical)) or transverse <= 0 or vertical <= 0:
        return False
    return max(transverse, vertical) <= 2.0 * extent and 0.5 <= vertical / transverse <= 2.0
