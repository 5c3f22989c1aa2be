"""Small geometric measures on point arrays, shared by traits and ground truth.

Every function takes plain arrays in metres and returns SI values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError


@dataclass(frozen=True)
class Rectangle:
    """A rectangle in the plane.

    ``width`` is the longer side and ``depth`` the shorter (m); ``angle`` is
    the direction of the longer side in degrees from the +x axis, in
    [0, 180); ``corners`` is (4, 2), counter-clockwise.
    """

    width: float
    depth: float
    angle: float
    corners: np.ndarray

    @property
    def area(self) -> float:
        return self.width * self.depth


def min_area_rectangle(xy: np.ndarray) -> Rectangle:
    """The minimum-area rectangle enclosing 2D points (rotating calipers).

    Parameters
    ----------
    xy : (N, 2) array, N >= 1

    The optimal rectangle has a side collinear with an edge of the convex
    hull, so only the hull's edge directions are tried. Degenerate inputs
    (one point, collinear points) give a zero-depth rectangle.
    """
    xy = _points(xy, 2)
    if len(xy) == 0:
        raise ValueError("min_area_rectangle needs at least one point")
    hull = _hull_2d(xy)
    if len(hull) < 3:  # a point or a segment
        direction = hull[-1] - hull[0]
        length = float(np.linalg.norm(direction))
        angle = float(np.degrees(np.arctan2(direction[1], direction[0])) % 180.0) if length > 0 else 0.0
        corners = np.array([hull[0], hull[-1], hull[-1], hull[0]])
        return Rectangle(length, 0.0, angle, corners)

    edges = np.roll(hull, -1, axis=0) - hull
    edges = edges[np.linalg.norm(edges, axis=1) > 0]
    angles = np.unique(np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))
    cos, sin = np.cos(angles), np.sin(angles)
    # Hull points in each candidate frame: u along the edge, v across it.
    u = hull[:, 0, None] * cos + hull[:, 1, None] * sin
    v = -hull[:, 0, None] * sin + hull[:, 1, None] * cos
    extent_u = u.max(axis=0) - u.min(axis=0)
    extent_v = v.max(axis=0) - v.min(axis=0)
    best = int(np.argmin(extent_u * extent_v))
    c, s = cos[best], sin[best]
    u0, u1 = u[:, best].min(), u[:, best].max()
    v0, v1 = v[:, best].min(), v[:, best].max()
    frame = np.array([[c, -s], [s, c]])  # columns: u and v axes in xy
    corners = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]]) @ frame.T
    eu, ev = extent_u[best], extent_v[best]
    long_angle = np.arctan2(s, c) if eu >= ev else np.arctan2(c, -s)
    return Rectangle(float(max(eu, ev)), float(min(eu, ev)), float(np.degrees(long_angle) % 180.0), corners)


def convex_hull(points: np.ndarray) -> ConvexHull | None:
    """The 3D convex hull of (N, 3) points, or ``None`` for flat or tiny sets."""
    points = _points(points, 3)
    if len(points) < 4:
        return None
    try:
        return ConvexHull(points)
    except QhullError:  # all points coplanar or collinear
        return None


def convex_hull_volume(points: np.ndarray) -> float:
    """Volume (m³) of the convex hull of (N, 3) points; 0 for flat or tiny sets."""
    hull = convex_hull(points)
    return 0.0 if hull is None else float(hull.volume)


def oriented_box_extents(points: np.ndarray) -> np.ndarray:
    """Side lengths (3,), largest first, of a tight oriented bounding box.

    The box is searched over the principal axes and over the minimum-area
    rectangles of the projections on each principal plane, keeping the box
    of least volume; for the thin, curved surfaces of leaves this is within
    a few per cent of the exact minimum-volume box.
    """
    points = _points(points, 3)
    if len(points) < 2:
        return np.zeros(3)
    centred = points - points.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    if axes.shape[0] < 3:
        axes = np.linalg.qr(np.vstack([axes, np.eye(3)]).T)[0].T[:3]
    best_volume, best_extents = np.inf, None
    for normal_index in range(3):
        normal = axes[normal_index]
        in_plane = np.delete(axes, normal_index, axis=0)
        rect = min_area_rectangle(centred @ in_plane.T)
        height = np.ptp(centred @ normal)
        extents = np.array([rect.width, rect.depth, height])
        volume = float(np.prod(extents))
        if volume < best_volume:
            best_volume, best_extents = volume, extents
    return np.sort(best_extents)[::-1]


def _points(values, dimension: int) -> np.ndarray:
    """``values`` as an (N, dimension) float array; any other shape is an error, not a reshape."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return values.reshape(0, dimension)
    if values.ndim != 2 or values.shape[1] != dimension:
        raise ValueError(f"expected an (N, {dimension}) array of points, got shape {values.shape}")
    return values


def _hull_2d(xy: np.ndarray) -> np.ndarray:
    """Vertices of the 2D convex hull, counter-clockwise (Qhull)."""
    pts = np.unique(xy, axis=0)
    if len(pts) < 3:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except QhullError:  # collinear: the two extreme points
        direction = pts[-1] - pts[0]
        t = pts @ direction
        return pts[[int(np.argmin(t)), int(np.argmax(t))]]
