"""Features matched across photos and triangulated with the GIVEN poses (no pose estimation).

Each photo is first undistorted into a pinhole image (:mod:`phenomvs.rig.undistort`). SIFT features
inside the (dilated) plant silhouette are matched between neighbouring views (optical axes within
``max_angle_deg``), guided by the known epipolar geometry: a feature's candidates are the features
within ``epipolar_px`` of its epipolar line (fundamental matrix ``F = K2^-T [t]x R K1^-1``), and
the ratio test and the mutual-best check run among those candidates only. On a plain white
background with wide baselines, unguided SIFT matching finds too few verified matches (free SfM
fails on the TomatoWUR views). Matches are triangulated linearly (DLT) with ``K [R | t]`` and kept
when in front of both cameras, reprojected within ``reprojection_px``, seen at a triangulation angle
of at least ``min_angle_deg``, and projected onto the silhouette in every view that sees them (wrong
matches along an epipolar line land on the background somewhere).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phenomvs.rig.model import Camera


@dataclass
class Triangulation:
    """Points (N, 3) metres in the cameras' frame, colours (N, 3) in [0, 1], and counts per stage."""

    points: np.ndarray
    colors: np.ndarray
    stats: dict = field(default_factory=dict)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental(cam1: Camera, cam2: Camera) -> np.ndarray:
    """(3, 3) fundamental matrix of two pinhole cameras: ``x2^T F x1 = 0`` (pixels, +0.5 convention)."""
    R = cam2.rotation @ cam1.rotation.T
    t = cam2.translation - R @ cam1.translation
    E = skew(t) @ R
    return np.linalg.inv(cam2.K).T @ E @ np.linalg.inv(cam1.K)


def epipolar_distance(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(N,) symmetric distance (pixels) of matches (N, 2) to each other's epipolar lines."""
    h1 = np.hstack([x1, np.ones((len(x1), 1))])
    h2 = np.hstack([x2, np.ones((len(x2), 1))])
    l2 = h1 @ F.T
    l1 = h2 @ F
    num = np.abs(np.sum(h2 * l2, axis=1))
    d2 = num / np.maximum(np.hypot(l2[:, 0], l2[:, 1]), 1e-12)
    d1 = num / np.maximum(np.hypot(l1[:, 0], l1[:, 1]), 1e-12)
    return np.maximum(d1, d2)


def triangulate_dlt(P1: np.ndarray, P2: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(N, 3) points from matches (N, 2) in two views with projection matrices (3, 4): linear DLT."""
    A = np.stack([x1[:, 0:1] * P1[2] - P1[0], x1[:, 1:2] * P1[2] - P1[1],
                  x2[:, 0:1] * P2[2] - P2[0], x2[:, 1:2] * P2[2] - P2[1]], axis=1)
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1]
    return X[:, :3] / X[:, 3:4]


def guided_matches(x1, d1, x2, d2, F, epipolar_px: float, ratio: float):
    """Mutual best descriptor matches among candidates near each other's epipolar lines.

    Returns matched pixels (M, 2), (M, 2) and the number that passed the ratio test alone (for the
    report). The ratio test runs among the epipolar candidates only, which is what lets wide-baseline
    pairs match: globally, a repeated leaf texture always has a near-equal second best.
    """
    d1 = d1.astype(np.float32)
    d2 = d2.astype(np.float32)
    dist = np.sqrt(np.maximum((d1 * d1).sum(1)[:, None] + (d2 * d2).sum(1)[None] - 2.0 * d1 @ d2.T, 0))
    # Plain ratio test (no geometry), for comparison.
    part = np.partition(dist, 1, axis=1)[:, :2]
    n_ratio = int(np.sum(part[:, 0] < ratio * part[:, 1]))
    h1 = np.hstack([x1, np.ones((len(x1), 1))])
    h2 = np.hstack([x2, np.ones((len(x2), 1))])
    l2 = h1 @ F.T  # epipolar lines in image 2 of the points of image 1
    l2 /= np.maximum(np.hypot(l2[:, 0], l2[:, 1]), 1e-12)[:, None]
    near = np.abs(l2 @ h2.T) < epipolar_px
    l1 = h2 @ F
    l1 /= np.maximum(np.hypot(l1[:, 0], l1[:, 1]), 1e-12)[:, None]
    near &= (np.abs(h1 @ l1.T) < epipolar_px)
    masked = np.where(near, dist, np.inf)
    if masked.shape[1] < 2:
        return np.zeros((0, 2)), np.zeros((0, 2)), n_ratio
    order = np.argsort(masked, axis=1)[:, :2]
    rows = np.arange(len(x1))
    best, second = masked[rows, order[:, 0]], masked[rows, order[:, 1]]
    ok = np.isfinite(best) & (best < ratio * second)
    back = np.argmin(masked, axis=0)
    ok &= back[order[:, 0]] == rows  # mutual best
    return x1[ok], x2[order[ok, 0]], n_ratio


def in_silhouettes(points: np.ndarray, cameras: list[Camera], silhouettes: list[np.ndarray],
                   misses_allowed: int = 0, tolerance_px: int = 2) -> np.ndarray:
    """(N,) bool: points whose projection is on (within ``tolerance_px`` of) the silhouette of every view
    that sees them (``misses_allowed`` views may disagree)."""
    import cv2

    misses = np.zeros(len(points), dtype=np.int32)
    kernel = np.ones((2 * tolerance_px + 1, 2 * tolerance_px + 1), np.uint8)
    for cam, sil in zip(cameras, silhouettes):
        grown = cv2.dilate(np.asarray(sil, np.uint8), kernel) > 0
        uv, z = cam.project(points)
        with np.errstate(invalid="ignore"):
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        idx = np.nonzero(ok)[0]
        hit = grown[uv[idx, 1].astype(int), uv[idx, 0].astype(int)]
        misses[idx[~hit]] += 1
    return misses <= misses_allowed


def view_pairs(cameras: list[Camera], max_angle_deg: float = 60.0) -> list[tuple[int, int]]:
    """Index pairs of cameras whose optical axes are within ``max_angle_deg``."""
    axes = np.array([c.axis for c in cameras])
    cos = axes @ axes.T
    limit = np.cos(np.radians(max_angle_deg))
    return [(i, j) for i in range(len(cameras)) for j in range(i + 1, len(cameras)) if cos[i, j] >= limit]


def triangulate_views(cameras: list[Camera], images: list[np.ndarray], silhouettes: list[np.ndarray],
                      max_features: int = 8000, ratio: float = 0.8, epipolar_px: float = 2.0,
                      reprojection_px: float = 2.0, min_angle_deg: float = 2.0, max_angle_deg: float = 75.0,
                      ) -> Triangulation:
    """Undistort, detect, match neighbouring views, verify with the known geometry, triangulate."""
    import cv2

    from phenomvs.rig.undistort import undistort_image

    sift = cv2.SIFT_create(nfeatures=max_features)
    pinholes, feats, rgbs = [], [], []
    for cam, image, sil in zip(cameras, images, silhouettes):
        und, pin = undistort_image(image, cam)
        und_sil, _ = undistort_image(np.asarray(sil, bool), cam)
        mask = cv2.dilate(und_sil.astype(np.uint8) * 255, np.ones((9, 9), np.uint8))
        gray = cv2.cvtColor(und, cv2.COLOR_RGB2GRAY)
        kps, desc = sift.detectAndCompute(gray, mask)
        xy = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2) + 0.5  # OpenCV centres -> +0.5
        pinholes.append(pin)
        feats.append((xy, desc))
        rgbs.append(und)
    points, colors = [], []
    stats = {"features": [int(len(f[0])) for f in feats], "pairs": 0, "ratio_matches": 0, "epipolar_matches": 0,
             "triangulated": 0}
    errors = []
    for i, j in view_pairs(pinholes, max_angle_deg):
        (x1, d1), (x2, d2) = feats[i], feats[j]
        if d1 is None or d2 is None or len(x1) < 2 or len(x2) < 2:
            continue
        stats["pairs"] += 1
        c1, c2 = pinholes[i], pinholes[j]
        a, b, n_ratio = guided_matches(x1, d1, x2, d2, fundamental(c1, c2), epipolar_px, ratio)
        stats["ratio_matches"] += n_ratio
        stats["epipolar_matches"] += int(len(a))
        if len(a) == 0:
            continue
        X = triangulate_dlt(c1.projection, c2.projection, a, b)
        uv1, z1 = c1.project(X, distorted=False)
        uv2, z2 = c2.project(X, distorted=False)
        err = np.maximum(np.linalg.norm(uv1 - a, axis=1), np.linalg.norm(uv2 - b, axis=1))
        r1 = X - c1.centre
        r2 = X - c2.centre
        cosang = np.sum(r1 * r2, axis=1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1))
        angle = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        keep = (z1 > 0) & (z2 > 0) & (err < reprojection_px) & (angle >= min_angle_deg)
        stats["triangulated"] += int(keep.sum())
        errors.extend(err[keep].tolist())
        points.append(X[keep])
        px = np.clip(a[keep] - 0.5, 0, None).astype(int)
        colors.append(rgbs[i][np.minimum(px[:, 1], c1.height - 1), np.minimum(px[:, 0], c1.width - 1)] / 255.0)
    pts = np.vstack(points) if points else np.zeros((0, 3))
    cols = np.vstack(colors).astype(np.float32) if colors else np.zeros((0, 3), np.float32)
    errs = np.asarray(errors)
    if len(pts):
        # A true plant point projects onto the plant in every view; wrong matches along an epipolar
        # line land on the background somewhere.
        inside = in_silhouettes(pts, cameras, silhouettes)
        pts, cols, errs = pts[inside], cols[inside], errs[inside]
    stats["in_silhouettes"] = int(len(pts))
    stats["median_reprojection_px"] = round(float(np.median(errs)), 3) if len(errs) else None
    return Triangulation(points=pts, colors=cols, stats=stats)
