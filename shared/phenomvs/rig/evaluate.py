"""Score a cloud against 2D masks: project it into each calibrated view and compare pixels.

The projected mask of a cloud is the union of one disk per point, of the point's footprint
(``point_size`` metres across, e.g. the voxel edge) at its depth; no occlusion is needed because a
silhouette is the union of everything in front of the background.

TomatoWUR annotation classes: 0 background, 1 leaves, 2 main stem, 3 pole, 4 side stem, 255
unlabeled (shadows, pot and parts nobody labelled: left out of every count).
"""

from __future__ import annotations

import numpy as np

from phenomvs.rig.model import Camera
from phenomvs.rig.silhouette import iou

PLANT_CLASSES = (1, 2, 4)
STEM_CLASSES = (2, 4)
POLE_CLASSES = (3,)
UNLABELED = 255


def projected_mask(points: np.ndarray, camera: Camera, point_size: float, min_radius_px: int = 1,
                   max_groups: int = 3) -> np.ndarray:
    """(H, W) bool: pixels of ``camera``'s photo covered by the points (N, 3, metres) as disks."""
    import cv2

    mask = np.zeros((camera.height, camera.width), dtype=np.uint8)
    if len(points) == 0:
        return mask.astype(bool)
    uv, z = camera.project(points)
    with np.errstate(invalid="ignore"):
        ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    uv, z = uv[ok], z[ok]
    radius = np.maximum(np.rint(0.5 * point_size * max(camera.fx, camera.fy) / z), min_radius_px).astype(int)
    cols, rows = uv[:, 0].astype(int), uv[:, 1].astype(int)
    # One dilation per radius group (vectorised); at most ``max_groups`` groups, each drawn with its
    # largest radius, so the footprint is never smaller than the point's.
    groups = np.unique(radius)
    if len(groups) > max_groups:
        edges = np.unique(np.percentile(radius, np.linspace(0, 100, max_groups + 1)[1:-1]).astype(int))
        bins = np.searchsorted(edges, radius, side="left")
        radius = np.array([radius[bins == b].max() for b in range(len(edges) + 1) if np.any(bins == b)])[
            np.unique(bins, return_inverse=True)[1]]
    for r in np.unique(radius):
        sel = radius == r
        layer = np.zeros_like(mask)
        layer[rows[sel], cols[sel]] = 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        mask |= cv2.dilate(layer, kernel)
    return mask.astype(bool)


def view_scores(points: np.ndarray, camera: Camera, labels: np.ndarray, point_size: float,
                plant_classes=PLANT_CLASSES, stem_classes=STEM_CLASSES) -> dict:
    """Per-view numbers: IoU with the plant classes, share of stem pixels covered, precision, recall.

    ``labels`` (H, W) uint8 in the photo's pixels; unlabeled pixels (255) are left out.
    """
    predicted = projected_mask(points, camera, point_size)
    valid = labels != UNLABELED
    plant = np.isin(labels, plant_classes)
    stem = np.isin(labels, stem_classes)
    inter = (predicted & plant & valid).sum()
    return {
        "iou": iou(predicted, plant, valid),
        "precision": float(inter / max((predicted & valid).sum(), 1)),
        "recall": float(inter / max(plant.sum(), 1)),
        "stem_coverage": float((predicted & stem).sum() / stem.sum()) if stem.any() else float("nan"),
        "plant_pixels": int(plant.sum()),
    }


def score_views(points: np.ndarray, cameras: list[Camera], label_maps: list[np.ndarray], point_size: float,
                **kwargs) -> dict:
    """``{camera name: view_scores}`` plus ``mean`` of each number over the views."""
    per_view = {cam.name: view_scores(points, cam, lab, point_size, **kwargs) for cam, lab in zip(cameras, label_maps)}
    keys = ("iou", "precision", "recall", "stem_coverage")
    mean = {k: float(np.nanmean([v[k] for v in per_view.values()])) for k in keys}
    minimum = {k: float(np.nanmin([v[k] for v in per_view.values()])) for k in keys}
    return {"views": per_view, "mean": mean, "min": minimum}
