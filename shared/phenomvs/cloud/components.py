"""Connected pieces of a point cloud: points joined through occupied neighbouring voxels."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from phenomvs.cloud.filters import voxel_keys


def connected_pieces(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Connected piece id (N,) of each point (26-connected voxels) and the point count of each piece.

    Works on the occupied voxels only (a dense grid of a 1.5 m plant at 2 mm
    has 10^8 cells): each voxel is joined to those of its 26 neighbours that
    are occupied, found by binary search among the sorted voxel keys.
    """
    keys, shape = voxel_keys(points, voxel)
    keys, shape = keys + 1, shape + 2  # a free border: neighbour keys never wrap around
    linear = np.ravel_multi_index(keys.T, shape)
    occupied, voxel_of_point = np.unique(linear, return_inverse=True)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    sources, targets = [], []
    for step in _HALF_NEIGHBOURHOOD:
        neighbour = occupied + int(step @ strides)
        found = np.minimum(np.searchsorted(occupied, neighbour), len(occupied) - 1)
        hit = occupied[found] == neighbour
        sources.append(np.flatnonzero(hit))
        targets.append(found[hit])
    source, target = np.concatenate(sources), np.concatenate(targets)
    graph = coo_matrix((np.ones(len(source), dtype=np.int8), (source, target)), shape=(len(occupied),) * 2)
    count, voxel_piece = connected_components(graph, directed=False)
    piece = voxel_piece[voxel_of_point.reshape(-1)]
    return piece, np.bincount(piece, minlength=count)


#: 13 of the 26 neighbour offsets, one of each opposite pair: edges are undirected.
_HALF_NEIGHBOURHOOD = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)]
)
