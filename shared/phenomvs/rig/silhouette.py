"""Plant silhouettes in photos with a plain, bright background (a cabinet's white walls).

The background model is the local brightness of the wall: the largest channel value, max-filtered
over a window wider than any leaf (so dark plant parts do not pull it down) and smoothed; it follows
the cabinet's uneven lighting and its corners. A pixel is plant when its brightness is below
``threshold`` times the background there. Shadows on the wall are lighter than the leaves
(ratio 0.6-0.9 against about 0.3 for leaves on the real TomatoWUR views), hence the default 0.75.
"""

from __future__ import annotations

import numpy as np

from phenomvs.errors import PhenoMVSError


def background_brightness(image: np.ndarray, window_px: int = 240, scale: int = 8) -> np.ndarray:
    """(H, W) float32 in [0, 1]: the wall's brightness behind each pixel of an (H, W, 3) uint8 photo."""
    import cv2

    value = np.asarray(image[..., :3], dtype=np.float32).max(axis=2) / 255.0
    h, w = value.shape
    small = cv2.resize(value, (max(1, w // scale), max(1, h // scale)), interpolation=cv2.INTER_AREA)
    k = max(3, (window_px // scale) | 1)
    bg = cv2.dilate(small, np.ones((k, k), np.uint8))
    bg = cv2.GaussianBlur(bg, (0, 0), k / 3.0)
    return cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR)


def plant_silhouette(image: np.ndarray, threshold: float = 0.75, window_px: int = 240,
                     min_area_px: int = 50) -> np.ndarray:
    """(H, W) bool: the dark object (plant, pole, pot) in front of a bright plain background.

    Specks smaller than ``min_area_px`` are dropped.
    """
    import cv2

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] < 3:
        raise PhenoMVSError("silhouettes need colour photos (H, W, 3)")
    if not 0 < threshold < 1:
        raise PhenoMVSError(f"silhouette threshold must be between 0 and 1, got {threshold}")
    value = image[..., :3].astype(np.float32).max(axis=2) / 255.0
    bg = background_brightness(image, window_px)
    if np.median(bg) < 0.25:
        raise PhenoMVSError("the background is not bright: silhouettes need a plain light background "
                            "(give masks instead)")
    mask = value < threshold * np.maximum(bg, 1e-3)
    if min_area_px > 0 and mask.any():
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_area_px
        keep[0] = False
        mask = keep[labels]
    return mask


def iou(predicted: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Intersection over union of two (H, W) bool masks, counted only where ``valid`` (NaN if both empty)."""
    predicted, truth = np.asarray(predicted, bool), np.asarray(truth, bool)
    if valid is not None:
        predicted, truth = predicted & valid, truth & valid
    union = (predicted | truth).sum()
    return float((predicted & truth).sum() / union) if union else float("nan")
