"""Shape from silhouette: coarse-to-fine voxel carving on a bounded grid (vectorised numpy).

A voxel survives when, in every view that sees it, its footprint touches the silhouette. Each level
tests voxel centres against the distance to the nearest silhouette pixel (one distance transform a
view), with the voxel's projected radius as tolerance, so a coarse voxel is only carved when none of
its volume can project onto the plant: coarse levels never cut away thin stems that finer levels
would keep. Survivors are split into 8 children for the next level. The result is the set of
finest-level voxels (a visual hull, in metres), and its surface voxels coloured from the photos.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.rig.model import Camera


@dataclass(frozen=True)
class CarveView:
    """One view for carving: its camera and the silhouette (H, W) bool in that camera's pixels."""

    camera: Camera
    silhouette: np.ndarray
    image: np.ndarray | None = None  # (H, W, 3) uint8 for colours, or None


@dataclass
class CarveResult:
    """Voxel centres (N, 3) metres, the voxel edge (metres), surface flags and colours."""

    centres: np.ndarray
    voxel: float
    surface: np.ndarray
    colors: np.ndarray | None
    levels: list[dict]

    @property
    def volume(self) -> float:
        """Hull volume, m^3."""
        return float(len(self.centres) * self.voxel ** 3)


def distance_to_silhouette(silhouette: np.ndarray) -> np.ndarray:
    """(H, W) float32: pixel distance from each pixel to the nearest silhouette pixel (0 inside)."""
    import cv2

    sil = np.asarray(silhouette, dtype=bool)
    if not sil.any():
        return np.full(sil.shape, np.inf, dtype=np.float32)
    return cv2.distanceTransform((~sil).astype(np.uint8), cv2.DIST_L2, 5)


def consistent(centres: np.ndarray, half_diag: float, views: list[CarveView], distances: list[np.ndarray],
               min_views: int, slack_px: float, misses_allowed: int = 0) -> np.ndarray:
    """(N,) bool: the voxels (centres, metres) that no view carves away.

    A view carves a voxel whose centre projects inside its image and farther than the voxel's
    projected radius (plus ``slack_px``) from its silhouette. Voxels seen by fewer than ``min_views``
    views are dropped (they are outside the captured volume). ``misses_allowed`` views may disagree
    (robustness to one bad silhouette).
    """
    n = len(centres)
    seen = np.zeros(n, dtype=np.int32)
    misses = np.zeros(n, dtype=np.int32)
    for view, dist in zip(views, distances):
        cam = view.camera
        uv, z = cam.project(centres)
        h, w = view.silhouette.shape
        with np.errstate(invalid="ignore"):
            inside = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.nonzero(inside)[0]
        cols = uv[idx, 0].astype(np.int64)
        rows = uv[idx, 1].astype(np.int64)
        radius = max(cam.fx, cam.fy) * half_diag / z[idx] + slack_px
        hit = dist[rows, cols] <= radius
        seen[idx] += 1
        misses[idx[~hit]] += 1
    return (seen >= min_views) & (misses <= misses_allowed)


def carve(views: list[CarveView], bounds: np.ndarray, voxel: float, start_voxel: float | None = None,
          min_views: int = 2, misses_allowed: int = 0, slack_px: float = 0.5, final_reach: float = 0.5,
          max_voxels: int = 20_000_000, progress=None) -> CarveResult:
    """Carve the box ``bounds`` ((2, 3): min and max corner, metres) down to voxels of ``voxel`` metres.

    ``start_voxel`` (default: about 16x ``voxel``, at most 1/8 of the box) is the first level's edge;
    each level halves it. Coarse levels keep a voxel when any part of it may project onto a
    silhouette (reach: its half-diagonal); the last level only when its centre projects within
    ``final_reach`` of that radius, so the hull is not inflated by a voxel all round. Raises when
    nothing survives (silhouettes inconsistent with the poses).
    """
    if not views:
        raise PhenoMVSError("carving needs at least one view with a silhouette")
    bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    size = bounds[1] - bounds[0]
    if not np.all(size > 0) or not voxel > 0:
        raise PhenoMVSError("carving box must have positive size and the voxel a positive edge")
    levels = 0
    edge = voxel
    target = start_voxel if start_voxel is not None else min(voxel * 16, size.max() / 8)
    while edge * 2 <= target:
        edge *= 2
        levels += 1
    counts = np.maximum(np.ceil(size / edge).astype(int), 1)
    if np.prod(counts) > max_voxels:
        raise PhenoMVSError(f"carving box {size.round(3).tolist()} m needs {int(np.prod(counts))} voxels at the "
                            f"first level; give a smaller box or a larger start voxel")
    grid = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), axis=-1).reshape(-1, 3)
    centres = bounds[0] + (grid + 0.5) * edge
    distances = [distance_to_silhouette(v.silhouette) for v in views]
    history = []
    offsets = (np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij"), axis=-1).reshape(-1, 3) * 0.25)
    for level in range(levels + 1):
        reach = edge * np.sqrt(3) / 2 * (final_reach if level == levels else 1.0)
        keep = consistent(centres, reach, views, distances, min_views, slack_px, misses_allowed)
        centres = centres[keep]
        history.append({"voxel_m": float(edge), "tested": int(len(keep)), "kept": int(keep.sum())})
        if progress is not None:
            progress(level / (levels + 1))
        if len(centres) == 0:
            raise PhenoMVSError("voxel carving left nothing: the silhouettes do not agree with the camera poses "
                                "(wrong pose convention, wrong photo for a camera, or an empty silhouette)")
        if level < levels:
            if len(centres) * 8 > max_voxels:
                raise PhenoMVSError(f"carving would need {len(centres) * 8} voxels at {edge / 2:.4f} m; "
                                    "use a larger voxel")
            centres = (centres[:, None, :] + offsets[None] * edge).reshape(-1, 3)
            edge /= 2
    surface = surface_voxels(centres, edge, bounds[0])
    colors = None
    if all(v.image is not None for v in views):
        colors = voxel_colors(centres[surface], views, edge)
    return CarveResult(centres=centres, voxel=float(edge), surface=surface, colors=colors, levels=history)


def surface_voxels(centres: np.ndarray, voxel: float, origin: np.ndarray) -> np.ndarray:
    """(N,) bool: voxels with at least one of their 6 face neighbours empty."""
    if len(centres) == 0:
        return np.zeros(0, dtype=bool)
    ijk = np.floor((centres - origin) / voxel).astype(np.int64)
    ijk -= ijk.min(axis=0) - 1
    dims = ijk.max(axis=0) + 2
    occupied = np.zeros(dims, dtype=bool)
    occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    interior = np.ones(len(centres), dtype=bool)
    for axis in range(3):
        for step in (-1, 1):
            nb = ijk.copy()
            nb[:, axis] += step
            interior &= occupied[nb[:, 0], nb[:, 1], nb[:, 2]]
    return ~interior


def voxel_colors(points: np.ndarray, views: list[CarveView], voxel: float | None = None) -> np.ndarray:
    """(N, 3) float32 colours in [0, 1] of surface points: the median over the views that see them.

    Visibility by a z-buffer of the points themselves on a grid of about one voxel footprint a cell:
    a point is seen when it lies within two voxels of the nearest point in its cell. Points seen by
    no view take the median over all views that hold them.
    """
    n = len(points)
    samples = np.full((len(views), n, 3), np.nan, dtype=np.float32)
    fallback = np.full((len(views), n, 3), np.nan, dtype=np.float32)
    for k, view in enumerate(views):
        cam = view.camera
        uv, z = cam.project(points)
        h, w = view.image.shape[:2]
        with np.errstate(invalid="ignore"):
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.nonzero(ok)[0]
        if len(idx) == 0:
            continue
        rgb = view.image[uv[idx, 1].astype(int), uv[idx, 0].astype(int), :3] / 255.0
        fallback[k, idx] = rgb
        if voxel is None:
            samples[k, idx] = rgb
            continue
        cell = max(1.0, float(np.median(max(cam.fx, cam.fy) * voxel / z[idx])))
        gc = (uv[idx, 0] / cell).astype(np.int64)
        gr = (uv[idx, 1] / cell).astype(np.int64)
        flat = gr * (int(w / cell) + 2) + gc
        zbuf = np.full(flat.max() + 1, np.inf)
        np.minimum.at(zbuf, flat, z[idx])
        seen = z[idx] <= zbuf[flat] + 2.0 * voxel
        samples[k, idx[seen]] = rgb[seen]
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            colors = np.nanmedian(samples, axis=0)
            missing = ~np.isfinite(colors[:, 0])
            if missing.any():
                colors[missing] = np.nanmedian(fallback[:, missing], axis=0)
    return np.nan_to_num(colors, nan=0.5).astype(np.float32)
