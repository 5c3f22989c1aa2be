"""Find and remove a plant's support pole: a long, thin, straight, near-vertical dark cylinder.

Two ways. From the photos (:func:`pole_from_views`, used by the rig pipeline): in each photo the
pole is the longest straight, near-vertical run of the darkest pixels (a probabilistic Hough
transform), refined by a least-squares line through the dark pixels along it; each such image line
and its camera centre span a plane, and the 3D pole is the line closest to the planes of the views
that agree (least squares with outlier views dropped). Its radius comes from the dark run's width.

From a cloud alone (:func:`find_pole`): the cloud must be in a gravity frame (z up, metres). Candidates are dark points (the pole is black;
leaves and stems are green and brighter). A RANSAC line through pairs of candidates, tilted at most
``max_tilt_deg`` from vertical, is scored by how many distinct height bins its inliers fill, so a
long straight run beats a dark leaf cluster. The pole's radius is a high percentile of the inliers'
distance to the refined axis. Removed: points within that radius (plus ``margin``) of the axis, over
the pole's height span. The masks of the real set say which pixels are pole, so the filter is
checked there by projection (``tests/test_rig_real.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pole:
    """Axis point (3,) and unit direction (3,), radius and height span (metres); ``inliers`` counted."""

    point: np.ndarray
    direction: np.ndarray
    radius: float
    z_range: tuple[float, float]
    inliers: int
    filled_fraction: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance of points (N, 3) to the axis, metres."""
        d = np.asarray(points) - self.point
        return np.linalg.norm(d - np.outer(d @ self.direction, self.direction), axis=1)

    def as_dict(self) -> dict:
        return {"point": self.point.round(4).tolist(), "direction": self.direction.round(4).tolist(),
                "radius_m": round(self.radius, 4), "z_range_m": [round(z, 4) if np.isfinite(z) else None for z in self.z_range],
                "inliers": self.inliers, "filled_fraction": round(self.filled_fraction, 3)}


def brightness(colors: np.ndarray) -> np.ndarray:
    """(N,) largest channel of (N, 3) colours in [0, 1]."""
    return np.asarray(colors, dtype=np.float32).max(axis=1)


def find_pole(points: np.ndarray, colors: np.ndarray | None, dark: float = 0.2, max_tilt_deg: float = 10.0,
              inlier_m: float = 0.008, bin_m: float = 0.02, min_length_m: float = 0.3, iterations: int = 400,
              seed: int = 0) -> Pole | None:
    """The best pole line in a z-up cloud, or None when nothing long, straight and dark is there."""
    points = np.asarray(points, dtype=np.float64)
    cand = points if colors is None else points[brightness(colors) < dark]
    if len(cand) < 20:
        return None
    rng = np.random.default_rng(seed)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    best, best_score = None, 0
    z_lo = cand[:, 2].min()
    for _ in range(iterations):
        i, j = rng.integers(0, len(cand), size=2)
        d = cand[j] - cand[i]
        n = np.linalg.norm(d)
        if n < min_length_m / 3 or abs(d[2]) / n < cos_tilt:
            continue
        d /= n
        rel = cand - cand[i]
        dist = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)
        inl = dist < inlier_m
        score = len(np.unique(((cand[inl, 2] - z_lo) / bin_m).astype(int)))
        if score > best_score:
            best_score, best = score, (cand[i].copy(), d, inl)
    if best is None:
        return None
    _, _, inl = best
    # Refine: principal axis of the inliers.
    pts = cand[inl]
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    direction = vt[0] if vt[0][2] > 0 else -vt[0]
    rel = pts - centre
    dist = np.linalg.norm(rel - np.outer(rel @ direction, direction), axis=1)
    z0, z1 = float(pts[:, 2].min()), float(pts[:, 2].max())
    length = z1 - z0
    filled = best_score * bin_m / max(length, bin_m)
    if length < min_length_m or filled < 0.5:
        return None
    radius = float(np.percentile(dist, 90))
    return Pole(point=centre, direction=direction, radius=radius, z_range=(z0, z1), inliers=int(inl.sum()),
                filled_fraction=float(min(filled, 1.0)))


def pole_points(points: np.ndarray, pole: Pole, margin: float = 0.003, colors: np.ndarray | None = None,
                dark: float | None = None) -> np.ndarray:
    """(N,) bool: the points on the pole (within its radius + ``margin`` of the axis, over its span).

    With ``colors`` and ``dark``, only points darker than ``dark`` go, which spares a green stem tied
    to the pole.
    """
    points = np.asarray(points)
    on = (pole.distance(points) <= pole.radius + margin)
    if np.isfinite(pole.z_range[0]) or np.isfinite(pole.z_range[1]):
        on &= (points[:, 2] >= pole.z_range[0] - margin) & (points[:, 2] <= pole.z_range[1] + margin)
    if colors is not None and dark is not None:
        on &= brightness(colors) < dark
    return on


# ------------------------------------------------------------------ from the photos


@dataclass(frozen=True)
class ImageLine:
    """A straight dark run in a photo: two end points (2, 2) in pixels and its width in pixels."""

    ends: np.ndarray
    width_px: float
    support: int


def dark_mask(image: np.ndarray, silhouette: np.ndarray, quantile: float = 35.0) -> np.ndarray:
    """(H, W) bool: the darkest, least coloured part of the silhouette (where a black pole is)."""
    rgb = np.asarray(image[..., :3], dtype=np.float32) / 255.0
    value = rgb.max(axis=2)
    chroma = value - rgb.min(axis=2)
    score = value + chroma
    inside = np.asarray(silhouette, bool)
    if inside.sum() < 100:
        return np.zeros_like(inside)
    return inside & (score <= np.percentile(score[inside], quantile))


def image_pole_line(image: np.ndarray, silhouette: np.ndarray, max_tilt_deg: float = 20.0,
                    min_length_frac: float = 0.25, max_darkness_ratio: float = 0.7) -> ImageLine | None:
    """The longest near-vertical straight dark run of a photo, or None.

    The run's pixels must be darker and greyer (brightness + chroma) than ``max_darkness_ratio`` times
    the silhouette's median, so a straight green stem is not taken for a pole.
    """
    import cv2

    dark = dark_mask(image, silhouette)
    h, w = dark.shape
    # Work at a quarter size: a pole a few pixels wide is still there, Hough is 16x cheaper.
    f = 4
    small = cv2.resize(dark.astype(np.uint8) * 255, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = (small > 64).astype(np.uint8) * 255
    min_len = int(min_length_frac * h / f)
    lines = cv2.HoughLinesP(small, 1, np.pi / 360, threshold=max(20, min_len // 2), minLineLength=min_len,
                            maxLineGap=max(4, min_len // 8))
    if lines is None:
        return None
    best, best_len = None, 0.0
    for x1, y1, x2, y2 in np.asarray(lines).reshape(-1, 4):
        dx, dy = x2 - x1, y2 - y1
        length = np.hypot(dx, dy)
        if abs(np.degrees(np.arctan2(abs(dx), abs(dy)))) > max_tilt_deg:
            continue
        if length > best_len:
            best, best_len = (x1, y1, x2, y2), length
    if best is None:
        return None
    x1, y1, x2, y2 = (np.array(best, dtype=np.float64) + 0.5) * f
    # Refine x = a y + b through the dark pixels near the Hough line, full resolution.
    rows, cols = np.nonzero(dark)
    slope = (x2 - x1) / (y2 - y1) if y2 != y1 else 0.0
    lo, hi = min(y1, y2), max(y1, y2)
    for tol in (4.0 * f, 3.0 * f):
        pred = x1 + slope * (rows + 0.5 - y1)
        near = (np.abs(cols + 0.5 - pred) < tol) & (rows + 0.5 >= lo - f) & (rows + 0.5 <= hi + f)
        if near.sum() < 20:
            return None
        A = np.stack([rows[near] + 0.5 - y1, np.ones(near.sum())], axis=1)
        (slope, b), *_ = np.linalg.lstsq(A, cols[near] + 0.5, rcond=None)
        x1 = b
    # A pole is black: much darker and greyer than the plant around it (a green stem is not).
    rgb = np.asarray(image[..., :3], dtype=np.float32) / 255.0
    score = rgb.max(axis=2) * 2.0 - rgb.min(axis=2)
    sil = np.asarray(silhouette, bool)
    line_score = float(np.median(score[rows[near], cols[near]]))
    if line_score > max_darkness_ratio * float(np.median(score[sil])):
        return None
    counts = np.bincount(rows[near], minlength=h)
    width = float(np.median(counts[counts > 0]))
    ys = rows[near] + 0.5
    ya, yb = float(ys.min()), float(ys.max())
    ends = np.array([[x1 + slope * (ya - y1), ya], [x1 + slope * (yb - y1), yb]])
    return ImageLine(ends=ends, width_px=width, support=int(near.sum()))


def _plane_of(camera, line: ImageLine) -> tuple[np.ndarray, float]:
    """Unit normal and offset (n . X = d) of the plane through the camera centre and the image line."""
    ts = np.linspace(0.0, 1.0, 9)[:, None]
    uv = line.ends[0] * (1 - ts) + line.ends[1] * ts
    rays = camera.pixel_rays(uv)
    # The rays of a straight pole lie in one plane (after undistortion): its normal is the
    # direction orthogonal to all of them.
    _, _, vt = np.linalg.svd(rays, full_matrices=False)
    n = vt[-1]
    return n, float(n @ camera.centre)


def pole_from_views(cameras, images, silhouettes, max_residual_deg: float = 1.0) -> tuple[Pole | None, dict]:
    """The 3D pole from its image lines (world frame, metres), and per-view details for the report."""
    planes, details = [], {}
    for cam, image, sil in zip(cameras, images, silhouettes):
        line = image_pole_line(image, sil)
        if line is None:
            details[cam.name] = None
            continue
        n, d = _plane_of(cam, line)
        planes.append((cam, line, n, d))
        details[cam.name] = {"ends_px": line.ends.round(1).tolist(), "width_px": round(line.width_px, 1)}
    if len(planes) < 3:
        return None, {"views": details, "reason": "pole seen as a straight line in fewer than 3 views"}
    used = list(range(len(planes)))
    line3d = None
    for _ in range(len(planes)):
        if len(used) < 3:
            return None, {"views": details, "reason": "pole seen as a straight line in fewer than 3 views"}
        N = np.array([planes[i][2] for i in used])
        D = np.array([planes[i][3] for i in used])
        _, _, vt = np.linalg.svd(N, full_matrices=False)
        direction = vt[-1]
        point, *_ = np.linalg.lstsq(N, D, rcond=None)
        # Residual of a view: angle between its plane and the line (direction . n) plus offset.
        residual = np.degrees(np.arcsin(np.clip(np.abs(N @ direction), 0, 1)))
        offset = np.abs(N @ point - D)
        dist = np.array([np.linalg.norm(planes[i][0].centre - point) for i in used])
        worst = int(np.argmax(residual + np.degrees(offset / dist)))
        line3d = (point, direction)
        if residual[worst] + np.degrees(offset[worst] / dist[worst]) <= max_residual_deg:
            break
        used.pop(worst)
    point, direction = line3d
    if direction[np.argmax(np.abs(direction))] < 0:
        direction = -direction
    widths = []
    for i in used:
        cam, line = planes[i][0], planes[i][1]
        depth = np.linalg.norm(cam.to_camera(point[None])[0])
        widths.append(line.width_px * depth / max(cam.fx, cam.fy))
    radius = float(np.median(widths) / 2.0)
    pole = Pole(point=point, direction=direction / np.linalg.norm(direction), radius=radius,
                z_range=(-np.inf, np.inf), inliers=len(used), filled_fraction=1.0)
    return pole, {"views": details, "views_used": [planes[i][0].name for i in used]}
