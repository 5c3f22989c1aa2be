"""Geometry of one fruit in its frame (``z`` the vertical axis, table at ``z = 0``), metres.

Small functions on (N, 3) arrays: surface denoising, the pedicle, the diameters, the completion
of the hidden underside from symmetry, a closed radial mesh, the fitted ellipsoid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from phenomvs.cloud.mesh import TriangleMesh


def denoise_surface(points: np.ndarray, k: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) projected onto the plane of their ``k`` nearest neighbours, and the mask (N,) of
    the points that lie on a surface.

    Projecting removes the noise along the surface normal (which inflates extents and hulls) while
    keeping the shape: on a fruit of radius R sampled every s, the flattening is ~ (k s^2) / (8 R),
    a few micrometres. A point further from its neighbours' plane than 4 robust sigmas of all
    such offsets (and than a twentieth of the neighbourhood's size) floats off the surface: a halo
    of stereo mismatches, which a hull or an extent would take for the fruit's skin.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) <= k:
        return points.copy(), np.ones(len(points), dtype=bool)
    _, neighbours = cKDTree(points).query(points, k=k)
    local = points[neighbours]  # (N, k, 3)
    centre = np.median(local, axis=1)
    centred = local - centre[:, None, :]
    covariance = np.einsum("nki,nkj->nij", centred, centred)
    _, vectors = np.linalg.eigh(covariance)
    normal = vectors[:, :, 0]
    offset = np.einsum("ni,ni->n", points - centre, normal)
    size = np.sqrt(np.einsum("nki,nki->n", centred, centred) / k)
    sigma = 1.4826 * np.median(np.abs(offset))
    on_surface = np.abs(offset) <= np.maximum(4.0 * sigma, 0.05 * size)
    return points - offset[:, None] * normal, on_surface


@dataclass(frozen=True)
class Pedicle:
    """The pedicle (stalk) standing on top of the fruit: base and tip (3,) m, length m, point mask."""

    base: np.ndarray
    tip: np.ndarray
    length: float
    mask: np.ndarray

    def as_dict(self) -> dict:
        return {"base": [float(v) for v in self.base], "tip": [float(v) for v in self.tip],
                "length": float(self.length), "points": int(self.mask.sum())}


def find_pedicle(points: np.ndarray, transverse: float, slice_height: float = 0.0005,
                 max_radius: float = 0.004, min_length: float = 0.002) -> Pedicle | None:
    """The pedicle: a thin column on top of the fruit (points (N, 3) in the fruit frame).

    Walks down from the highest point in slices; while a slice's points lie within
    ``max_radius`` (m, at most a fifth of the fruit's width; 95th percentile about the slice's
    median) and the slices stay on one line, it is pedicle. The column ends where the fruit's
    shoulders enter the slice. Returns None for a column shorter than ``min_length`` (a dome's
    tip is that thin for a fraction of a millimetre only).
    """
    z = points[:, 2]
    top = float(z.max())
    radius_limit = min(max_radius, 0.2 * transverse)
    centres = []
    base = top
    depth = 0.0
    while depth < 0.05:
        low = top - depth - slice_height
        in_slice = (z > low) & (z <= top - depth)
        if in_slice.sum() >= 3:
            xy = points[in_slice, :2]
            centre = np.median(xy, axis=0)
            reach = np.percentile(np.linalg.norm(xy - centre, axis=1), 95)
            if reach > radius_limit or (centres and np.linalg.norm(centre - centres[-1]) > radius_limit):
                break
            centres.append(centre)
        base = low
        depth += slice_height
    length = top - base
    if not centres or length < min_length:
        return None
    lowest = centres[-1]
    axis = np.array(centres)
    heights = top - slice_height * (np.arange(len(axis)) + 0.5)
    # Points of the column: within the radius of the column's axis at their height.
    axis_at = np.column_stack([np.interp(z, heights[::-1], axis[::-1, 0]), np.interp(z, heights[::-1], axis[::-1, 1])])
    column = (z > base) & (np.linalg.norm(points[:, :2] - axis_at, axis=1) < 1.2 * radius_limit)
    tip_points = points[column & (z > top - 2 * slice_height)]
    tip = tip_points.mean(axis=0) if len(tip_points) else np.array([*centres[0], top])
    return Pedicle(base=np.array([lowest[0], lowest[1], base]), tip=tip, length=float(length), mask=column)


def robust_top(z: np.ndarray, rank: int = 5) -> float:
    """The ``rank``-th highest value of z (m): the top of the surface without its last stray points."""
    z = np.asarray(z)
    rank = min(rank, len(z))
    return float(np.partition(z, len(z) - rank)[len(z) - rank])


def feret_diameters(xy: np.ndarray, directions: int = 180, trim: int = 3) -> tuple[float, float, float]:
    """Largest and smallest width (m) of 2D points (N, 2) over ``directions`` directions, and the
    angle (deg) of the largest. The width in a direction is the spread of the projections without
    the ``trim`` extreme points at each end (stray points do not make a fruit wider)."""
    xy = np.asarray(xy, dtype=np.float64)
    angles = np.linspace(0.0, np.pi, directions, endpoint=False)
    axes = np.column_stack([np.cos(angles), np.sin(angles)])
    projection = xy @ axes.T  # (N, D)
    n = len(xy)
    trim = min(trim, max((n - 2) // 2, 0))
    ordered = np.partition(projection, [trim, n - 1 - trim], axis=0)
    width = ordered[n - 1 - trim] - ordered[trim]
    best = int(np.argmax(width))
    return float(width[best]), float(width.min()), float(np.degrees(angles[best]))


def fit_vertical_ellipsoid(points: np.ndarray) -> dict | None:
    """Least-squares ellipsoid with one axis vertical (points (N, 3), fruit frame).

    The quadric ``a x^2 + b y^2 + c xy + d z^2 + e x + f y + g z = 1`` is linear in its seven
    coefficients. Returns ``{"center", "axes" (diameters, m: two transverse, largest first, then
    vertical), "azimuth" (deg, of the first), "volume" (m^3)}``, or None when the fit is not an
    ellipsoid (too few points, or a saddle from a sliver of surface).
    """
    if len(points) < 20:
        return None
    centre0 = points.mean(axis=0)
    scale = float(np.max(np.ptp(points, axis=0))) or 1.0
    x, y, z = ((points - centre0) / scale).T
    design = np.column_stack([x * x, y * y, x * y, z * z, x, y, z])
    try:
        coef, *_ = np.linalg.lstsq(design, np.ones(len(points)), rcond=None)
    except np.linalg.LinAlgError:
        return None
    a, b, c, d, e, f, g = coef
    quad = np.array([[a, c / 2], [c / 2, b]])
    try:
        centre_xy = np.linalg.solve(2 * quad, -np.array([e, f]))
    except np.linalg.LinAlgError:
        return None
    if d <= 0:
        return None
    centre_z = -g / (2 * d)
    rhs = 1.0 + centre_xy @ quad @ centre_xy + d * centre_z**2
    values, vectors = np.linalg.eigh(quad)
    if values.min() <= 0 or rhs <= 0:
        return None
    semi_xy = np.sqrt(rhs / values) * scale
    semi_z = float(np.sqrt(rhs / d) * scale)
    order = np.argsort(semi_xy)[::-1]
    semi_xy = semi_xy[order]
    first = vectors[:, order[0]]
    centre = centre0 + scale * np.array([centre_xy[0], centre_xy[1], centre_z])
    return {"center": [float(v) for v in centre],
            "axes": [float(2 * semi_xy[0]), float(2 * semi_xy[1]), float(2 * semi_z)],
            "azimuth": float(np.degrees(np.arctan2(first[1], first[0])) % 180.0),
            "volume": float(4.0 / 3.0 * np.pi * semi_xy[0] * semi_xy[1] * semi_z)}


def fit_spheroid(points: np.ndarray) -> dict | None:
    """Least-squares spheroid with a vertical axis: ``u (x^2 + y^2) + v z^2 + p x + q y + w z = 1``.

    Five coefficients, so it stays stable on a fruit seen from one side (a fruit on a plant).
    Returns ``{"center", "transverse", "vertical"}`` (diameters, m) or None when not a spheroid.
    """
    if len(points) < 10:
        return None
    centre0 = points.mean(axis=0)
    scale = float(np.max(np.ptp(points, axis=0))) or 1.0
    x, y, z = ((points - centre0) / scale).T
    design = np.column_stack([x * x + y * y, z * z, x, y, z])
    coef, *_ = np.linalg.lstsq(design, np.ones(len(points)), rcond=None)
    u, v, p, q, w = coef
    if u <= 0 or v <= 0:
        return None
    cx, cy, cz = -p / (2 * u), -q / (2 * u), -w / (2 * v)
    rhs = 1.0 + u * (cx * cx + cy * cy) + v * cz * cz
    if rhs <= 0:
        return None
    return {"center": [float(t) for t in centre0 + scale * np.array([cx, cy, cz])],
            "transverse": float(2 * np.sqrt(rhs / u) * scale), "vertical": float(2 * np.sqrt(rhs / v) * scale)}


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere (algebraic): centre (3,) and radius (m) of points (N >= 4, 3)."""
    centre0 = points.mean(axis=0)
    p = points - centre0
    design = np.column_stack([2 * p, np.ones(len(p))])
    coef, *_ = np.linalg.lstsq(design, np.sum(p * p, axis=1), rcond=None)
    centre = coef[:3]
    radius = float(np.sqrt(max(coef[3] + centre @ centre, 0.0)))
    return centre0 + centre, radius


def complete_underside(points: np.ndarray, axis_xy: np.ndarray, contact_z: float = 0.0,
                       spacing: float | None = None, min_gap: float = 0.02) -> np.ndarray:
    """Points (M, 3) on the hidden underside of a fruit seen from above, from its symmetry.

    The fruit is taken as rotationally symmetric about the vertical axis through ``axis_xy``
    (2,) and resting on the table at ``contact_z``: below the lowest well-seen height, its
    profile (radius against height) is continued by a superelliptic arc fitted to the visible
    lower half, down to the contact point on the axis; each azimuth keeps the radius ratio it
    has at the lowest visible height (oval and lobed fruits stay so). Returns an empty array
    when the unseen band is lower than ``min_gap`` times the fruit's height.
    """
    rel = points - [axis_xy[0], axis_xy[1], 0.0]
    radius = np.hypot(rel[:, 0], rel[:, 1])
    azimuth = np.arctan2(rel[:, 1], rel[:, 0])
    z = points[:, 2]
    height = float(z.max() - contact_z)
    # Equator: the height of the widest slice.
    edges = np.linspace(contact_z, z.max(), 41)
    slice_of = np.clip(np.digitize(z, edges) - 1, 0, 39)
    widest = np.zeros(40)
    for i in range(40):
        inside = radius[slice_of == i]
        widest[i] = np.percentile(inside, 95) if len(inside) >= 8 else 0.0
    equator_slice = int(np.argmax(widest))
    z_eq = 0.5 * (edges[equator_slice] + edges[equator_slice + 1])
    r_eq = float(widest[equator_slice])
    # Lowest height where the ring is seen all round (every 30-degree sector has points).
    sectors = np.floor((azimuth + np.pi) / (np.pi / 6)).astype(int) % 12
    z_low = z_eq
    for i in range(equator_slice, -1, -1):
        member = slice_of == i
        if member.sum() < 12 or len(np.unique(sectors[member])) < 12:
            break
        z_low = edges[i]
    depth_eq = z_eq - contact_z
    if z_low - contact_z < min_gap * height or depth_eq <= 0 or r_eq <= 0:
        return np.zeros((0, 3))
    # Fit the exponent n of r = r_eq (1 - ((z_eq - z) / depth_eq)^n)^(1/n) on the seen lower part.
    lower = (z >= z_low) & (z <= z_eq)
    s = np.clip((z_eq - z[lower]) / depth_eq, 0.0, 1.0)
    best_n, best_err = 2.0, np.inf
    for n in np.linspace(1.6, 3.5, 20):
        model = r_eq * (1.0 - s**n) ** (1.0 / n)
        err = float(np.median(np.abs(radius[lower] - model)))
        if err < best_err:
            best_n, best_err = n, err
    # Azimuthal shape at the lowest seen ring, as a ratio to the ring's mean.
    ring = (z >= z_low) & (z < z_low + max(0.05 * height, 1e-3))
    bins = 36
    ratio = np.ones(bins)
    ring_bin = np.floor((azimuth[ring] + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    mean_r = np.median(radius[ring]) if ring.any() else 0.0
    if mean_r > 0:
        for b in range(bins):
            members = radius[ring][ring_bin == b]
            if len(members) >= 3:
                ratio[b] = np.median(members) / mean_r
    spacing = spacing or max(height / 60.0, 1e-4)
    rows = []
    for level in np.arange(contact_z, z_low, spacing):
        s = np.clip((z_eq - level) / depth_eq, 0.0, 1.0)
        r = r_eq * max(1.0 - s**best_n, 0.0) ** (1.0 / best_n)
        count = max(int(2 * np.pi * r / spacing), 1)
        phi = np.linspace(-np.pi, np.pi, count, endpoint=False)
        scale = ratio[np.floor((phi + np.pi) / (2 * np.pi) * bins).astype(int) % bins]
        rows.append(np.column_stack([axis_xy[0] + r * scale * np.cos(phi), axis_xy[1] + r * scale * np.sin(phi),
                                     np.full(count, level)]))
    return np.vstack(rows) if rows else np.zeros((0, 3))


def radial_mesh(points: np.ndarray, centre: np.ndarray, subdivisions: int = 4) -> TriangleMesh:
    """A closed, watertight mesh of a star-shaped body: an icosphere whose vertices are moved to the
    median distance of the points within a small cone around their direction from ``centre`` (3,).

    Directions with no points (holes) take the mean of their neighbours, repeated until every
    vertex has a radius; a light Laplacian smoothing of the radii follows. Points (N, 3), metres.
    """
    vertices, triangles = icosphere(subdivisions)
    rel = points - centre
    distance = np.linalg.norm(rel, axis=1)
    directions = rel / np.maximum(distance[:, None], 1e-12)
    cone = 1.5 * _mean_edge_angle(vertices, triangles)
    tree = cKDTree(directions)
    chord = 2.0 * np.sin(cone / 2.0)
    radius = np.full(len(vertices), np.nan)
    for i, members in enumerate(tree.query_ball_point(vertices, chord)):
        if len(members) >= 3:
            radius[i] = np.median(distance[members])
    neighbours = _vertex_neighbours(len(vertices), triangles)
    for _ in range(200):
        missing = np.flatnonzero(np.isnan(radius))
        if not len(missing):
            break
        fill = np.array([np.nanmean(radius[neighbours[i]]) if np.isfinite(radius[neighbours[i]]).any() else np.nan
                         for i in missing])
        radius[missing] = fill
    if np.isnan(radius).any():
        radius[np.isnan(radius)] = np.nanmedian(radius)
    for _ in range(2):
        radius = 0.5 * radius + 0.5 * np.array([radius[n].mean() for n in neighbours])
    return TriangleMesh(vertices=centre + vertices * radius[:, None], triangles=triangles)


def mesh_volume(mesh: TriangleMesh) -> float:
    """Enclosed volume (m^3) of a closed, consistently oriented triangle mesh."""
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    return float(abs(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


def hull_volume(points: np.ndarray) -> float | None:
    """Convex-hull volume (m^3) of points (N, 3), or None for a flat or tiny set."""
    if len(points) < 4:
        return None
    try:
        return float(ConvexHull(points).volume)
    except QhullError:
        return None


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: vertices (V, 3) and outward-oriented triangles (F, 3)."""
    phi = (1.0 + 5**0.5) / 2.0
    vertices = np.array([[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0], [0, -1, phi], [0, 1, phi],
                         [0, -1, -phi], [0, 1, -phi], [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]],
                        dtype=np.float64)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                      [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    vertices /= np.linalg.norm(vertices, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = vertices[unique[:, 0]] + vertices[unique[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        index = inverse.reshape(3, -1).T + len(vertices)  # midpoints of edges (01, 12, 20) per face
        vertices = np.vstack([vertices, mid])
        a, b, c = faces.T
        ab, bc, ca = index.T
        faces = np.vstack([np.column_stack([a, ab, ca]), np.column_stack([b, bc, ab]),
                           np.column_stack([c, ca, bc]), np.column_stack([ab, bc, ca])])
    return vertices, faces


def _vertex_neighbours(count: int, triangles: np.ndarray) -> list[np.ndarray]:
    edges = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.unique(np.sort(np.vstack([edges, edges[:, ::-1]]), axis=1), axis=0)
    both = np.vstack([edges, edges[:, ::-1]])
    order = np.argsort(both[:, 0], kind="stable")
    both = both[order]
    splits = np.searchsorted(both[:, 0], np.arange(1, count))
    return np.split(both[:, 1], splits)


def _mean_edge_angle(vertices: np.ndarray, triangles: np.ndarray) -> float:
    a, b = vertices[triangles[:, 0]], vertices[triangles[:, 1]]
    return float(np.mean(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1))))
