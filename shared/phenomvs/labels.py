"""Organ classes: the per-point ``label`` field and the per-organ ``instance`` field.

Every labelled cloud or mesh in PhenoMVS (the digital twin's, the segmentation's
output, a user's manual labels) uses these codes, so that tools agree on them.
``instance`` numbers the organs of one class from 1 (leaf 1, leaf 2, ... from
the bottom of the main stem); 0 means none.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Organ(IntEnum):
    """Class codes of the ``label`` field."""

    BACKGROUND = 0  #: ground, pot, substrate, table, anything not plant
    STEM = 1  #: main stem and side shoots
    LEAF = 2  #: petiole, rachis and leaflets of a compound leaf
    FRUIT = 3
    FLOWER = 4
    PEDUNCLE = 5  #: truss stalks and pedicels holding fruit and flowers


#: Name of the per-point class field in PhenoMVS' own files.
LABEL_FIELD = "label"
#: Name of the per-point instance field in PhenoMVS' own files.
INSTANCE_FIELD = "instance"


def plant_mask(labels: np.ndarray) -> np.ndarray:
    """Boolean mask (N,) of points whose class is a plant organ.

    Any code other than ``BACKGROUND`` counts as plant, and negative codes
    (often "unlabelled" in other tools) count as background.
    """
    labels = np.asarray(labels)
    return labels > Organ.BACKGROUND
