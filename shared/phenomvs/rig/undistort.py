"""Undistort photos and masks into pinhole images (every model of :mod:`phenomvs.rig.model`).

Each pixel of the pinhole image is traced to the photo through the exact forward lens model
(:func:`phenomvs.rig.model.distort`; for the division model that is its closed-form inverse), then
sampled with ``cv2.remap``: bilinear for photos, nearest for label masks. The pinhole camera keeps
the photo's size, focal lengths and principal point unless told otherwise.
"""

from __future__ import annotations

import numpy as np

from phenomvs.rig.model import Camera, distort


def undistortion_maps(camera: Camera, pinhole: Camera | None = None) -> tuple[np.ndarray, np.ndarray, Camera]:
    """Maps (H', W') float32 ``map_x, map_y`` into the photo (OpenCV's integer pixel centres) and the pinhole camera."""
    target = pinhole if pinhole is not None else camera.as_pinhole()
    cols, rows = np.meshgrid(np.arange(target.width, dtype=np.float64) + 0.5,
                             np.arange(target.height, dtype=np.float64) + 0.5)
    xy = np.stack([(cols.ravel() - target.cx) / target.fx, (rows.ravel() - target.cy) / target.fy], axis=1)
    xy_d = distort(xy, camera.model, camera.distortion)
    # -0.5: OpenCV samples with the centre of pixel (0, 0) at (0, 0).
    map_x = (camera.fx * xy_d[:, 0] + camera.cx - 0.5).reshape(target.height, target.width).astype(np.float32)
    map_y = (camera.fy * xy_d[:, 1] + camera.cy - 0.5).reshape(target.height, target.width).astype(np.float32)
    return np.nan_to_num(map_x, nan=-1.0), np.nan_to_num(map_y, nan=-1.0), target


def undistort_image(image: np.ndarray, camera: Camera, pinhole: Camera | None = None,
                    labels: bool = False) -> tuple[np.ndarray, Camera]:
    """A photo (or, with ``labels``, a label mask) resampled into the pinhole camera; and that camera."""
    import cv2

    map_x, map_y, target = undistortion_maps(camera, pinhole)
    image = np.asarray(image)
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.remap(src, map_x, map_y, cv2.INTER_NEAREST if labels or image.dtype == bool else cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return (out.astype(bool) if image.dtype == bool else out), target


def distort_image(image: np.ndarray, pinhole: Camera, camera: Camera, labels: bool = False) -> np.ndarray:
    """The inverse resampling: a pinhole image back into the distorted photo's pixels."""
    import cv2

    from phenomvs.rig.model import undistort_points

    cols, rows = np.meshgrid(np.arange(camera.width, dtype=np.float64) + 0.5,
                             np.arange(camera.height, dtype=np.float64) + 0.5)
    xy_d = np.stack([(cols.ravel() - camera.cx) / camera.fx, (rows.ravel() - camera.cy) / camera.fy], axis=1)
    xy = undistort_points(xy_d, camera.model, camera.distortion)
    map_x = (pinhole.fx * xy[:, 0] + pinhole.cx - 0.5).reshape(camera.height, camera.width).astype(np.float32)
    map_y = (pinhole.fy * xy[:, 1] + pinhole.cy - 0.5).reshape(camera.height, camera.width).astype(np.float32)
    image = np.asarray(image)
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.remap(src, map_x, map_y, cv2.INTER_NEAREST if labels or image.dtype == bool else cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool) if image.dtype == bool else out
