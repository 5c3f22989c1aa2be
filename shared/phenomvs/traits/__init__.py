"""Phenotypic traits as TRAITS.md defines them."""

from phenomvs.traits.plant import plant_traits
from phenomvs.traits.result import SCHEMA, TRAIT_KEYS, TRAIT_UNITS, build_result

__all__ = ["plant_traits", "build_result", "SCHEMA", "TRAIT_KEYS", "TRAIT_UNITS"]
