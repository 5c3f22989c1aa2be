"""Plant-level traits of TRAITS.md from the plant's points in the gravity frame."""

from __future__ import annotations

import numpy as np

from phenomvs.geometry import convex_hull, min_area_rectangle


def plant_traits(points: np.ndarray, ground_found: bool = True) -> dict[str, float | None]:
    """``plant_height`` ... ``bbox_volume`` of TRAITS.md.

    Parameters
    ----------
    points : (N, 3) float, metres, the plant only, gravity frame (``z`` up;
        the ground at ``z = 0`` when ``ground_found``)
    ground_found : without a ground plane the height is measured from the
        lowest plant point, as TRAITS.md says

    Returns a dict of floats (m, m², m³, ratios). A trait that cannot be
    measured (ratios of a plant of zero width or depth, the volume of a flat
    one) is ``None``, with its reason under ``_<key>_reason``, which
    :func:`~phenomvs.traits.result.build_result` turns into a warning.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"plant_traits needs an (N >= 1, 3) array of points, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("plant_traits needs finite coordinates (drop NaN and infinite points first)")
    base = 0.0 if ground_found else float(points[:, 2].min())
    height = max(float(points[:, 2].max()) - base, 0.0)
    hull = convex_hull(points)
    # The ground projection's hull is spanned by the 3D hull's vertices: a few hundred, not millions.
    rectangle = min_area_rectangle(points[hull.vertices, :2] if hull is not None else points[:, :2])
    width, depth = rectangle.width, rectangle.depth
    return {
        "plant_height": height,
        "plant_width": width,
        "plant_depth": depth,
        "canopy_area": width * depth,
        "primary_ratio": height / width if width > 0 else None,
        "_primary_ratio_reason": None if width > 0 else "the plant has no width (its points stand on a line)",
        "secondary_ratio": height / depth if depth > 0 else None,
        "_secondary_ratio_reason": None if depth > 0 else "the plant has no depth (its points stand in a vertical plane)",
        "plant_volume": float(hull.volume) if hull is not None else None,
        "_plant_volume_reason": None if hull is not None else "the plant's points are flat or too few for a 3D hull",
        "bbox_volume": height * width * depth,
    }
