"""The ground plane (soil, pot rim, substrate slab or table) and the gravity frame.

A multi-view-stereo cloud comes in an arbitrary pose. The ground is the one
plane that the plant stands on, and three facts tell it from a leaf or a pot
wall that is just as flat:

- it is a large *connected* flat patch (RANSAC planes that merely cut
  through leaves, or the thin ring where a pot wall crosses a plane, are not);
- nothing of the scene lies below it except what stands under its own
  footprint (pot walls, slab sides, table legs);
- over the patch's centre the plant rises, while under it nothing can be
  seen: soil, a slab or a table top hide what is beneath them. This is also
  what says which side is up.

:func:`find_ground` peels planes off the cloud with RANSAC, keeps those that
pass, and takes the largest; :func:`ground_alignment` then gives the rigid
transform that puts it at ``z = 0`` with ``z`` up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from phenomvs.cloud.filters import median_spacing, thin_indices


@dataclass(frozen=True)
class GroundPlane:
    """A plane ``normal . x + offset = 0`` with ``normal`` pointing up, into the plant's side.

    ``inlier_rms`` is the RMS distance (m) of its supporting points,
    ``footprint_area`` the area (m²) of the largest connected flat patch
    that supports it, and ``footprint_centre`` (3,) that patch's centroid.
    """

    normal: np.ndarray
    offset: float
    inlier_rms: float
    footprint_area: float
    footprint_centre: np.ndarray

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Height (N,) of each point above the plane, metres."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset

    def as_dict(self) -> dict:
        return {"normal": [round(float(v), 6) for v in self.normal], "offset": round(float(self.offset), 6)}


@dataclass(frozen=True)
class GroundOptions:
    """Settings of :func:`find_ground`; the defaults suit plants of 2 cm to 2 m.

    ``work_points`` bounds the size of the downsampled copy searched;
    ``max_planes`` is how many planes RANSAC peels off, each from
    ``ransac_iterations`` hypotheses; ``threshold`` is the RANSAC inlier
    distance (m), ``None`` to derive it from the point spacing;
    ``min_patch_fraction`` is the least share of the searched points on a
    ground patch; ``min_area`` (m²) is the least area of a ground patch:
    smaller flat patches are leaves (a seedling's cotyledon is a flat patch
    with the plant to one side of it), even in a seedling tray;
    ``max_below_fraction`` is the largest share of the scene allowed below
    the plane beside its footprint; ``max_tilt_deg`` is how far the ground
    may lean from a given ``up``; ``seed`` makes the search repeatable.
    """

    work_points: int = 60_000
    max_planes: int = 10
    ransac_iterations: int = 600
    threshold: float | None = None
    min_patch_fraction: float = 0.01
    min_area: float = 1e-3
    max_below_fraction: float = 0.05
    max_tilt_deg: float = 20.0
    seed: int = 0


# ------------------------------------------------------------------ RANSAC


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float,
    iterations: int = 600,
    rng: np.random.Generator | None = None,
    score_points: int = 8_000,
) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane with most points within ``threshold`` metres, refined by least squares.

    Returns ``(normal (3,), offset, inlier mask (N,))``; the normal's sign is
    arbitrary. Candidate planes come from triplets of neighbouring points
    (:func:`_local_triplets`) and are scored in vectorised batches, on a random
    subset of ``score_points`` (the ranking of planes by support is the same
    on a few thousand points as on all of them).
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        raise ValueError("a plane needs at least three points")
    rng = rng or np.random.default_rng(0)
    scored = points if len(points) <= score_points else points[rng.choice(len(points), score_points, replace=False)]
    tree = cKDTree(points)
    best_count, best_plane = -1, None
    batch = 128
    for start in range(0, iterations, batch):
        size = min(batch, iterations - start)
        triplets = points[_local_triplets(tree, len(points), size, rng)]
        normals = np.cross(triplets[:, 1] - triplets[:, 0], triplets[:, 2] - triplets[:, 0])
        length = np.linalg.norm(normals, axis=1)
        valid = length > 1e-12
        if not valid.any():
            continue
        normals = normals[valid] / length[valid, None]
        offsets = -np.einsum("ij,ij->i", normals, triplets[valid, 0])
        counts = (np.abs(scored @ normals.T + offsets) < threshold).sum(axis=0)
        best = int(np.argmax(counts))
        if counts[best] > best_count:
            best_count, best_plane = int(counts[best]), (normals[best], offsets[best])
    if best_plane is None:
        raise ValueError("all sampled point triplets were collinear")
    normal, offset = best_plane
    inliers = np.abs(points @ normal + offset) < threshold
    normal, offset = fit_plane_lstsq(points[inliers])
    return normal, offset, np.abs(points @ normal + offset) < threshold


def _local_triplets(tree: cKDTree, n: int, count: int, rng: np.random.Generator, k: int = 48) -> np.ndarray:
    """Indices (count, 3) of point triplets, each a random point and two of its ``k`` nearest.

    Three points drawn from the whole cloud all land on the soil with the
    cube of its share of the points (1 in 2000 when the soil is 8 % of a big
    plant's cloud); drawn from one neighbourhood, with its share itself.
    """
    anchors = rng.integers(0, n, size=count)
    _, neighbours = tree.query(tree.data[anchors], k=min(k + 1, n))
    pick = rng.integers(1, neighbours.shape[1], size=(count, 2))
    return np.column_stack([anchors, np.take_along_axis(neighbours, pick, axis=1)])


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (total least squares) through (N >= 3, 3) points."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return normal, float(-normal @ centroid)


def fit_plane_robust(points: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, float]:
    """Least-squares plane refitted on the points within 2.5 robust sigmas of the last fit.

    A rim or a leaf lying on the soil pulls a plain least-squares fit; the
    trimmed refit keeps the soil's own plane.
    """
    normal, offset = fit_plane_lstsq(points)
    for _ in range(rounds):
        residual = np.abs(points @ normal + offset)
        sigma = 1.4826 * np.median(residual) + 1e-9
        inliers = residual < 2.5 * sigma
        if inliers.sum() < 3 or inliers.all():
            break
        normal, offset = fit_plane_lstsq(points[inliers])
    return normal, offset


# --------------------------------------------------------------- footprint


@dataclass(frozen=True)
class _Footprint:
    """The largest connected patch of a plane's inliers, rasterised in the plane."""

    basis: np.ndarray  # (2, 3): in-plane axes u, v
    origin: np.ndarray  # (2,) grid corner in (u, v)
    cell: float
    mask: np.ndarray  # (H, W) bool
    patch: np.ndarray  # (N,) bool over the plane's inliers: points on the patch

    @property
    def area(self) -> float:
        return float(self.mask.sum()) * self.cell**2

    def contains(self, points: np.ndarray, grow_cells: int = 0) -> np.ndarray:
        """Mask (N,) of points whose projection falls on the patch, grown by ``grow_cells``."""
        mask = ndimage.binary_dilation(self.mask, iterations=grow_cells) if grow_cells > 0 else self.mask
        return self._hits(points, mask)

    def centre_contains(self, points: np.ndarray, depth: float = 0.6) -> np.ndarray:
        """Mask (N,) of points whose projection falls on the patch's centre.

        The centre is where the distance to the patch's edge is at least
        ``depth`` times its largest value: the middle 40 % of a pot's soil
        disk (in radius), the middle strip of a slab. Pot walls and rims, even
        the lower walls of a tapering pot, stand outside it.
        """
        inset = ndimage.distance_transform_edt(np.pad(self.mask, 1))[1:-1, 1:-1]
        return self._hits(points, inset >= depth * inset.max())

    def _hits(self, points: np.ndarray, mask: np.ndarray) -> np.ndarray:
        ij = np.floor((points @ self.basis.T - self.origin) / self.cell).astype(np.int64)
        inside = (ij >= 0).all(axis=1) & (ij[:, 0] < mask.shape[0]) & (ij[:, 1] < mask.shape[1])
        hit = np.zeros(len(points), dtype=bool)
        hit[inside] = mask[ij[inside, 0], ij[inside, 1]]
        return hit


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def _largest_patch(inlier_points: np.ndarray, normal: np.ndarray, cell: float) -> _Footprint:
    basis = _plane_basis(normal)
    uv = inlier_points @ basis.T
    origin = uv.min(axis=0) - cell
    ij = np.floor((uv - origin) / cell).astype(np.int64)
    shape = ij.max(axis=0) + 2
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    square = np.ones((3, 3), dtype=bool)
    # Close one-cell gaps (uneven density), then open: the thin rings and lines where a pot wall or
    # a stem crosses the plane are no ground, and would join the soil to what stands beside it.
    solid = ndimage.binary_opening(ndimage.binary_closing(grid, structure=square) | grid, structure=square)
    labels, count = ndimage.label(solid, structure=square)
    if count == 0:  # nothing thicker than a line: keep the raw cells, the patch will be too small
        labels, count = ndimage.label(grid, structure=square)
    point_labels = labels[ij[:, 0], ij[:, 1]]
    sizes = np.bincount(point_labels, minlength=count + 1)
    sizes[0] = 0
    best = int(np.argmax(sizes))
    # The patch's holes (where a pot stands on a table, or the stem on the soil) belong to it.
    return _Footprint(basis, origin, cell, ndimage.binary_fill_holes(labels == best), point_labels == best)


# ------------------------------------------------------------------ search


@dataclass(frozen=True)
class _Candidate:
    normal: np.ndarray
    offset: float
    footprint: _Footprint
    patch_points: np.ndarray


def find_ground(
    points: np.ndarray,
    up: np.ndarray | None = None,
    plant: np.ndarray | None = None,
    options: GroundOptions = GroundOptions(),
) -> GroundPlane | None:
    """Find the plane the plant stands on, or ``None`` when the cloud shows none.

    Parameters
    ----------
    points : (N, 3) float, metres, any pose
    up : (3,) optional; when given, only planes within ``max_tilt_deg`` of it
        are considered and the normal points along it
    plant : (N,) bool, optional; points known to be plant (user labels): the
        ground is sought among the others and the plant must lie above it
    """
    points = np.asarray(points, dtype=np.float64)
    rng = np.random.default_rng(options.seed)
    work, work_plant = _working_set(points, plant, options)
    search = work if work_plant is None else work[~work_plant]
    if len(search) < 50 or np.linalg.matrix_rank(search - search.mean(axis=0), tol=1e-9) < 3:
        return None  # too few points, or all on one line or plane: nothing stands on anything
    spacing = max(median_spacing(work, sample=5_000), 1e-5)
    threshold = options.threshold or float(np.clip(2.0 * spacing, 5e-4, 0.01))
    cell = float(np.clip(3.0 * spacing, 1e-3, 0.03))

    extent = float(np.ptp(work, axis=0).max())
    scale = _Scale(threshold, cell, margin=max(2 * cell, min(0.01, 0.05 * extent)))

    best, best_score = None, 0.0
    for candidate in _peel_planes(search, threshold, cell, options, rng):
        if len(candidate.patch_points) < options.min_patch_fraction * len(search):
            continue
        if candidate.footprint.area < options.min_area:
            continue
        normal = _orient(candidate, work, work_plant, up, scale)
        if normal is None:
            continue
        if up is not None and _angle_deg(normal, up) > options.max_tilt_deg:
            continue
        offset = candidate.offset if normal @ candidate.normal > 0 else -candidate.offset
        height = work @ normal + offset
        off_plane = np.abs(height) > 3 * threshold
        below_outside = (height < -3 * threshold) & ~candidate.footprint.contains(work, grow_cells=_cells(scale.margin, cell))
        below_fraction = below_outside.sum() / max(off_plane.sum(), 1)
        if below_fraction > options.max_below_fraction:
            continue  # scene below the plane beside its footprint: a leaf, a wall, not the ground
        score = candidate.footprint.area * (1.0 - below_fraction / options.max_below_fraction)
        if score > best_score:
            patch = candidate.patch_points
            rms = float(np.sqrt(np.mean((patch @ normal + offset) ** 2)))
            best_score = score
            best = GroundPlane(normal, float(offset), rms, candidate.footprint.area, patch.mean(axis=0))
    return best


@dataclass(frozen=True)
class _Scale:
    """Distances (m) the tests use, set from the point spacing and the scene's size."""

    threshold: float  # RANSAC inlier distance
    cell: float  # raster cell of a plane's footprint
    margin: float  # how far beyond its footprint a ground's support may reach (pot wall, rim)


def _working_set(points, plant, options):
    """A voxel-thinned copy of at most ``work_points`` points (with their plant flags)."""
    index = thin_indices(points, options.work_points, seed=options.seed)
    return points[index], None if plant is None else np.asarray(plant)[index]


def _peel_planes(points, threshold, cell, options, rng):
    """Yield up to ``max_planes`` planes, each found by RANSAC on what the previous left."""
    remaining = points
    for _ in range(options.max_planes):
        if len(remaining) < 50:
            return
        normal, offset, inliers = fit_plane_ransac(remaining, threshold, options.ransac_iterations, rng)
        if inliers.sum() < 3:
            return
        footprint = _largest_patch(remaining[inliers], normal, cell)
        # Refit on the patch's inner part (the rings where a pot wall or rim cross the plane tilt it),
        # choosing the inliers anew each round from a band that narrows: a tilted plane's own band
        # holds only a strip of the soil, and a strip cannot correct the tilt across it.
        inner = footprint.centre_contains(remaining, depth=0.25)
        for band in (4.0, 2.0, 1.0):
            fit_points = remaining[inner & (np.abs(remaining @ normal + offset) < band * threshold)]
            if len(fit_points) < 50:
                break
            normal, offset = fit_plane_robust(fit_points)
        # The refined plane's own inliers and patch: RANSAC's tilted band may have held half the soil.
        inliers = np.abs(remaining @ normal + offset) < threshold
        footprint = _largest_patch(remaining[inliers], normal, cell)
        patch_points = remaining[inliers][footprint.patch]
        yield _Candidate(normal, offset, footprint, patch_points)
        remaining = remaining[~inliers]


def _orient(candidate, points, plant, up, scale: _Scale) -> np.ndarray | None:
    """The candidate's normal, signed to point into the plant's side, or ``None`` if it is no ground.

    The user's ``up`` or plant labels decide when given. Otherwise the
    plant must be seen over the patch's centre and (almost) nothing under
    it: soil, a slab or a table top hide what is beneath them, while the stem
    rises above. A leaf has the plant on both sides, a pot wall nothing on
    either, so both are rejected here.
    """
    normal = candidate.normal
    height = points @ normal + candidate.offset
    if up is not None:
        return normal if normal @ up > 0 else -normal
    if plant is not None:
        if not plant.any():
            return None
        return normal if np.median(height[plant]) > 0 else -normal

    # Only the column over the patch's centre counts: pot walls and rims stand at its edge, on both
    # sides of it. The column starts clear of the patch's own roughness (noise, a tilt of the fit).
    centre = candidate.footprint.centre_contains(points)
    rough = np.sqrt(np.mean((candidate.patch_points @ normal + candidate.offset) ** 2))
    column = (np.abs(height) > max(2 * scale.threshold, 4 * rough)) & centre
    above, below = int((column & (height > 0)).sum()), int((column & (height < 0)).sum())
    if max(above, below) < 10 or min(above, below) > 0.2 * max(above, below):
        return None
    return normal if above > below else -normal


def excess_green(colors: np.ndarray) -> np.ndarray:
    """Excess-green index ``2g - r - b`` (N,) of chromatic coordinates, in [-1, 2].

    Computed on chromaticity (each channel over the sum) so that shading
    does not change it; black points get 0.
    """
    colors = np.asarray(colors, dtype=np.float32)
    total = colors.sum(axis=1, keepdims=True)
    chroma = np.divide(colors, total, out=np.zeros_like(colors), where=total > 1e-6)
    return 2.0 * chroma[:, 1] - chroma[:, 0] - chroma[:, 2]


# ---------------------------------------------------------------- alignment


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` onto unit vector ``b``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(a @ b)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        # Opposite vectors: half a turn about any axis perpendicular to a.
        perpendicular = _plane_basis(a)[0]
        return 2.0 * np.outer(perpendicular, perpendicular) - np.eye(3)
    k = axis / sin
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * skew + (1 - cos) * skew @ skew


def ground_alignment(ground: GroundPlane) -> np.ndarray:
    """4x4 rigid transform into the gravity frame: ground at ``z = 0``, ``z`` up.

    The ground patch's centre goes to ``x = y = 0``.
    """
    rotation = rotation_between(ground.normal, [0.0, 0.0, 1.0])
    centre = rotation @ ground.footprint_centre
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = [-centre[0], -centre[1], ground.offset]
    return transform


def up_alignment(up: np.ndarray) -> np.ndarray:
    """4x4 rotation taking the direction ``up`` onto ``+z``."""
    transform = np.eye(4)
    transform[:3, :3] = rotation_between(up, [0.0, 0.0, 1.0])
    return transform


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _cells(distance: float, cell: float) -> int:
    return max(1, int(round(distance / cell)))
