"""The trait result object of TRAITS.md: its keys, and how it is assembled.

Each stage of the pipeline contributes the traits it measures; every trait
that no stage measured is ``null`` with a reason in ``quality.warnings``.
"""

from __future__ import annotations

import math
from typing import Any

SCHEMA = "phenomvs.traits/1"

#: Plant-level keys of TRAITS.md in the order the result lists them, with the
#: reason given while the stage that measures them is missing.
TRAIT_KEYS: dict[str, str] = {
    "plant_height": "",
    "plant_width": "",
    "plant_depth": "",
    "canopy_area": "",
    "primary_ratio": "",
    "secondary_ratio": "",
    "plant_volume": "",
    "bbox_volume": "",
    "stem_length": "needs the main-stem skeleton and its nodes (not measured yet)",
    "node_number": "needs the main-stem skeleton and its nodes (not measured yet)",
    "internode_lengths": "needs the main-stem skeleton and its nodes (not measured yet)",
    "internode_length_mean": "needs the main-stem skeleton and its nodes (not measured yet)",
    "stem_diameters": "needs the main-stem skeleton and its nodes (not measured yet)",
    "leaf_number": "needs stem/leaf segmentation (not measured yet)",
    "leaves": "needs stem/leaf segmentation (not measured yet)",
    "total_leaf_area": "needs stem/leaf segmentation (not measured yet)",
    "phyllotaxy_angles": "needs stem/leaf segmentation (not measured yet)",
    "fruit_count": "needs fruit detection (not measured yet)",
    "fruits": "needs fruit detection (not measured yet)",
}

#: Units of the scalar and list traits, for tables and exports.
TRAIT_UNITS: dict[str, str] = {
    "plant_height": "m", "plant_width": "m", "plant_depth": "m", "canopy_area": "m²",
    "primary_ratio": "1", "secondary_ratio": "1", "plant_volume": "m³", "bbox_volume": "m³",
    "stem_length": "m", "node_number": "count", "internode_lengths": "m", "internode_length_mean": "m",
    "stem_diameters": "m", "leaf_number": "count", "total_leaf_area": "m²", "phyllotaxy_angles": "deg",
    "fruit_count": "count",
}


def build_result(
    traits: dict[str, Any],
    *,
    ground: dict | None,
    points: int,
    warnings: list[str] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble the result object: schema header, every trait key, quality.

    ``traits`` holds what the stages measured; keys of :data:`TRAIT_KEYS`
    absent from it (or ``None``, or not finite) become ``null`` with a
    warning. ``extra`` goes in after the traits (alignment, timings ...).
    """
    warnings = list(warnings or [])
    result: dict[str, Any] = {"schema": SCHEMA, "units": "SI", "ground": ground}
    result.update(trait_values(traits, TRAIT_KEYS, warnings, non_finite="could not be computed from this cloud"))
    result.update(extra or {})
    result["quality"] = {"points": int(points), "warnings": warnings}
    return result


def trait_values(traits: dict[str, Any], keys: dict[str, str], warnings: list[str],
                 non_finite: str | None = None) -> dict[str, Any]:
    """Every key of ``keys`` with its measured value, or ``None`` with a warning appended to ``warnings``.

    The reason is ``traits["_<key>_reason"]`` when a stage gave one, else ``non_finite`` for a value
    that is not finite (when given), else the key's default reason in ``keys``.
    """
    values: dict[str, Any] = {}
    for key, reason in keys.items():
        value = traits.get(key)
        if isinstance(value, float) and not math.isfinite(value):
            value = None
            reason = non_finite or reason
        if value is None:
            warnings.append(f"{key}: {traits.get(f'_{key}_reason') or reason or 'could not be measured'}")
        values[key] = value
    return values
