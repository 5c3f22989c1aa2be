"""Traits of tomato fruits: one picked fruit from captures on a table, and fruits on a plant.

:func:`measure_fruit` follows the 3DPhenoMVS protocol (a pedicle-up capture A, a pedicle-front
capture B registered onto it, the table normal as the vertical); :func:`fruits_on_plant` gives
the diameters of each fruit instance of a segmented plant from its visible side.
"""

from phenomvs.fruit.measure import FROM_A, FROM_B, FROM_COMPLETION, FruitMeasurement, FruitOptions, measure_fruit
from phenomvs.fruit.plant import fruits_on_plant
from phenomvs.fruit.result import FRUIT_SCHEMA, FRUIT_TRAIT_KEYS, FRUIT_TRAIT_UNITS, build_fruit_result

__all__ = [
    "FROM_A", "FROM_B", "FROM_COMPLETION", "FRUIT_SCHEMA", "FRUIT_TRAIT_KEYS", "FRUIT_TRAIT_UNITS",
    "FruitMeasurement", "FruitOptions", "build_fruit_result", "fruits_on_plant", "measure_fruit",
]
