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

    Returns a dict of floats (m, m², m³, ratios); ratios are ``None`` for a
    plant of zero width or depth.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise ValueError("plant_traits needs at least one point")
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
        "secondary_ratio": height / depth if depth > 0 else None,
        "plant_volume": float(hull.volume) if hull is not None else 0.0,
        "bbox_volume": height * width * depth,
    }
