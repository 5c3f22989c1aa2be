"""The fruit result object: the five fruit traits of TRAITS.md, their units, nulls with a reason."""

from __future__ import annotations

from typing import Any

from phenomvs.traits.result import trait_values

FRUIT_SCHEMA = "phenomvs.fruit/1"

#: The fruit traits of TRAITS.md, in order, with the reason given when one is missing.
FRUIT_TRAIT_KEYS: dict[str, str] = {
    "fruit_volume": "the fruit's points span no volume",
    "fruit_area": "no closed mesh could be fitted to the fruit's points",
    "vertical_diameter": "the fruit's top could not be found",
    "transverse_diameter": "the fruit's outline could not be found",
    "fruit_shape_index": "needs both diameters",
}

#: Units of the fruit traits and of the extras beside them.
FRUIT_TRAIT_UNITS: dict[str, str] = {
    "fruit_volume": "m³", "fruit_area": "m²", "vertical_diameter": "m", "transverse_diameter": "m",
    "fruit_shape_index": "1", "mesh_volume": "m³", "ellipsoid.axes": "m", "ellipsoid.volume": "m³",
    "pedicle.length": "m",
}


def build_fruit_result(traits: dict[str, Any], *, points: int, warnings: list[str] | None = None,
                       extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Assemble a fruit result: schema header, every trait key (None or not finite -> null with a
    warning, a reason from ``traits["_<key>_reason"]`` when given), the extras, quality."""
    warnings = list(warnings or [])
    result: dict[str, Any] = {"schema": FRUIT_SCHEMA, "units": "SI"}
    result.update(trait_values(traits, FRUIT_TRAIT_KEYS, warnings))
    result.update(extra or {})
    result["quality"] = {"points": int(points), "warnings": warnings}
    return result
