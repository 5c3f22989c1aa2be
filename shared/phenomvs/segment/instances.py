"""Organ instances from per-point class labels alone (a user's manual labels without instances)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.cloud.components import connected_pieces
from phenomvs.cloud.filters import neighbour_distances
from phenomvs.labels import Organ

#: Classes whose organs are numbered (leaf k, fruit k).
COUNTED = (Organ.LEAF, Organ.FRUIT)


def instances_from_labels(points: np.ndarray, label: np.ndarray, min_points: int = 30) -> np.ndarray:
    """Instance ids (N,) for the leaf and fruit points: connected pieces, numbered bottom up.

    Each class's points are split into connected pieces (voxels of about
    twice the point spacing); a piece of fewer than ``min_points`` points
    joins the nearest large piece of its class. Pieces are numbered 1.. by
    their lowest point, which for leaves is near where they leave the stem.
    Other classes get 0.
    """
    points = np.asarray(points, dtype=np.float64)
    label = np.asarray(label)
    instance = np.zeros(len(points), dtype=np.int32)
    for organ in COUNTED:
        members = np.flatnonzero(label == organ)
        if len(members) == 0:
            continue
        _, distance = neighbour_distances(points[members], k=4)
        voxel = float(np.clip(1.5 * np.percentile(distance[:, -1], 90), 1e-3, 0.02)) if distance.size else 2e-3
        piece, sizes = connected_pieces(points[members], voxel)
        large = np.flatnonzero(sizes >= min_points)
        if len(large) == 0:
            large = np.array([int(np.argmax(sizes))])
        # Small pieces take the nearest large piece's id.
        is_large = np.isin(piece, large)
        if not is_large.all():
            _, nearest = cKDTree(points[members][is_large]).query(points[members][~is_large])
            piece = piece.copy()
            piece[~is_large] = piece[is_large][nearest]
        lowest = np.full(len(sizes), np.inf)
        np.minimum.at(lowest, piece, points[members, 2])
        order = large[np.argsort(lowest[large])]
        number = np.zeros(len(sizes), dtype=np.int32)
        number[order] = np.arange(1, len(order) + 1)
        instance[members] = number[piece]
    return instance
