"""Skeleton from geodesic level sets (after Xu, Gossett and Chen 2007).

Points are joined into a neighbour graph; the geodesic (shortest-path)
distance from the base sorts them into bands of equal distance; each band
falls apart into rings, one per branch it crosses; the ring centroids are
the skeleton's nodes and each ring links to the ring below it that it
touches most. Branch points appear where one ring has two rings above it.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from phenomvs.cloud.filters import median_spacing, voxel_downsample_indices
from phenomvs.skeleton.graph import bridge_components, drop_small_components, knn_graph, root_index, subset, twig_mask
from phenomvs.skeleton.registry import register_method
from phenomvs.skeleton.skeleton import Skeleton


@register_method("levelset")
def levelset_skeleton(
    points: np.ndarray,
    *,
    root: np.ndarray | int | None = None,
    up: np.ndarray = (0.0, 0.0, 1.0),
    voxel_size: float | None = None,
    k: int = 10,
    bin_width: float | None = None,
    bin_factor: float = 2.5,
    root_band: float | None = None,
    min_component: int | None = None,
    prune_length: float | None = None,
) -> Skeleton:
    """Curve skeleton (metres) of points (N, 3) by geodesic level sets.

    Options
    -------
    root : a point (3,) near the base, or an index into ``points``; default
        the lowest point along ``up``
    up : (3,) the vertical, for the default root
    voxel_size : thinning voxel (m); default 1.5x the median point spacing,
        which also evens out uneven density
    k : neighbours per point in the graph
    bin_width : width (m) of a level set; default ``bin_factor`` x the
        90th percentile of the graph's edges, wide enough that each ring is
        connected within itself where the cloud is sparse
    root_band : points this close (m, along ``up``-distance to the root) are
        all sources, so the first level sets are flat slices rather than
        circles round one point; default one bin width
    min_component : graph pieces with fewer points are noise and dropped
        (default 0.5 % of the points, 3 to 50); the rest are bridged
    prune_length : twigs shorter than this (m) are removed; default 2 bins,
        and never less than 2.5x the radius of the ring they leave (a
        half-broken ring makes a stub about one radius long)
    """
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    root_point = _root_point(points, root, up)
    pts = _thin(points, voxel_size)
    if len(pts) < 3:
        return Skeleton(nodes=pts.mean(axis=0, keepdims=True), edges=np.zeros((0, 2)), root=0)

    graph, pts = _connected_graph(pts, k, min_component)
    edge_w = graph.data
    width = float(bin_width) if bin_width else bin_factor * float(np.percentile(edge_w, 90))
    band = width if root_band is None else float(root_band)

    geodesic, pred = _geodesic_from_base(graph, pts, root_point, up, band)
    level = np.floor(geodesic / width).astype(np.int64)
    ring = _rings(graph, level)
    skeleton, ring_radius = _ring_tree(pts, graph, level, ring, geodesic, pred)
    shortest = 2.0 * width if prune_length is None else float(prune_length)
    keep = twig_mask(skeleton, np.maximum(shortest, 2.5 * ring_radius))
    tips = _end_extensions(skeleton, pts, ring)
    return _with_extensions(subset(skeleton, keep), tips[keep])


def _end_extensions(skeleton: Skeleton, pts: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Per node (R, 3): where the skeleton would end if the node were an end.

    A ring centroid sits half a bin short of the organ's end (and of the
    base); the end is the ring's farthest reach beyond its centroid, along
    the direction from the neighbouring node. Computed for every node as
    seen from its first neighbour; only the ends use it.
    """
    nodes = skeleton.nodes
    neighbour = np.full(len(nodes), -1, dtype=np.int64)
    e = skeleton.edges
    neighbour[e[:, 0]] = e[:, 1]
    neighbour[e[:, 1]] = e[:, 0]
    direction = nodes - nodes[np.where(neighbour >= 0, neighbour, np.arange(len(nodes)))]
    norm = np.linalg.norm(direction, axis=1, keepdims=True)
    direction = np.where(norm > 0, direction / np.where(norm > 0, norm, 1.0), 0.0)
    reach = np.zeros(len(nodes))
    np.maximum.at(reach, ring, np.einsum("ij,ij->i", pts - nodes[ring], direction[ring]))
    return nodes + reach[:, None] * direction


def _with_extensions(skeleton: Skeleton, tips: np.ndarray) -> Skeleton:
    """The skeleton with a new node at ``tips`` (M, 3) beyond each end (degree-1 node), the root's too."""
    ends = np.flatnonzero(skeleton.degree() == 1)
    far = np.linalg.norm(tips[ends] - skeleton.nodes[ends], axis=1) > 1e-9
    ends = ends[far]
    new = skeleton.n_nodes + np.arange(len(ends))
    root = skeleton.root
    if root is not None and root in ends:
        root = int(new[np.flatnonzero(ends == root)[0]])
    return Skeleton(
        nodes=np.vstack([skeleton.nodes, tips[ends]]),
        edges=np.vstack([skeleton.edges, np.column_stack([ends, new])]),
        root=root,
    )


def _root_point(points: np.ndarray, root: np.ndarray | int | None, up: np.ndarray) -> np.ndarray:
    """The root as a coordinate (3,) so that it survives thinning."""
    if root is not None and np.ndim(root) == 0:
        return points[int(root)]
    return points[root_index(points, root, up)] if root is None else np.asarray(root, dtype=np.float64)


def _thin(points: np.ndarray, voxel_size: float | None) -> np.ndarray:
    """Voxel-thinned points (M, 3): fewer points and an even density for the graph."""
    size = 1.5 * median_spacing(points) if voxel_size is None else float(voxel_size)
    return points if size <= 0 else points[voxel_downsample_indices(points, size)]


def _connected_graph(pts: np.ndarray, k: int, min_component: int | None) -> tuple[csr_matrix, np.ndarray]:
    """One-piece neighbour graph over the points that are not isolated noise, and those points."""
    # Long kNN edges are the ones that jump between separate surfaces; cap them at a few spacings.
    graph = knn_graph(pts, k)
    cap = 3.0 * float(np.median(graph.data))
    graph = knn_graph(pts, k, max_edge=cap)
    min_size = int(np.clip(0.005 * len(pts), 3, 50)) if min_component is None else int(min_component)
    keep = drop_small_components(graph, min_size)
    if not keep.all():
        pts = pts[keep]
        graph = graph[keep][:, keep].tocsr()
    return bridge_components(pts, graph), pts


def _geodesic_from_base(
    graph: csr_matrix, pts: np.ndarray, root_point: np.ndarray, up: np.ndarray, band: float
) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distance (M,) from the base band and the shortest-path predecessors (M,)."""
    r = int(np.argmin(np.linalg.norm(pts - root_point, axis=1)))
    # Sources: the points near the root that are not higher than it by more than a band.
    near = np.linalg.norm(pts - pts[r], axis=1) < 4.0 * band
    sources = np.flatnonzero(near & ((pts - pts[r]) @ up < band))
    sources = np.union1d(sources, [r])
    dist, pred, _ = dijkstra(graph, directed=False, indices=sources, min_only=True, return_predecessors=True)
    return dist, pred


def _rings(graph: csr_matrix, level: np.ndarray) -> np.ndarray:
    """Ring id (M,) of each point: connected pieces of the graph within one level set."""
    g = graph.tocoo()
    same = level[g.row] == level[g.col]
    n = len(level)
    within = coo_matrix((np.ones(int(same.sum())), (g.row[same], g.col[same])), shape=(n, n)).tocsr()
    return connected_components(within, directed=False)[1]


def _ring_tree(
    pts: np.ndarray, graph: csr_matrix, level: np.ndarray, ring: np.ndarray, geodesic: np.ndarray, pred: np.ndarray
) -> tuple[Skeleton, np.ndarray]:
    """Ring centroids as nodes; each ring linked to the ring one level down that shares most graph edges.

    Also returns each ring's radius (R,): the mean distance (m) of its points to its centroid.
    """
    n_rings = int(ring.max()) + 1
    count = np.bincount(ring, minlength=n_rings).astype(np.float64)
    nodes = np.column_stack([np.bincount(ring, weights=pts[:, a], minlength=n_rings) for a in range(3)]) / count[:, None]
    radius = np.bincount(ring, weights=np.linalg.norm(pts - nodes[ring], axis=1), minlength=n_rings) / count
    ring_level = np.zeros(n_rings, dtype=np.int64)
    ring_level[ring] = level

    g = graph.tocoo()
    step = level[g.col] == level[g.row] + 1  # edge from a lower point (row) to one a level up (col)
    child, parent = ring[g.col[step]], ring[g.row[step]]
    links = coo_matrix((np.ones(len(child)), (child, parent)), shape=(n_rings, n_rings)).tocsr().tocoo()
    best_parent = np.full(n_rings, -1, dtype=np.int64)
    if links.nnz:
        order = np.lexsort((-links.data, links.row))  # per child, most shared edges first
        first = order[np.r_[True, links.row[order[1:]] != links.row[order[:-1]]]]
        best_parent[links.row[first]] = links.col[first]

    # Rings reached only over a long bridge edge (a hole wider than a bin)
    # have no neighbour one level down: link them where their shortest path came from.
    orphan = np.flatnonzero((best_parent < 0) & (ring_level > 0))
    if len(orphan):
        lowest = _lowest_point_per_ring(ring, geodesic, n_rings)
        for r in orphan:
            p = pred[lowest[r]]
            if p >= 0 and ring[p] != r:
                best_parent[r] = ring[p]

    # The biggest ring of the first level is the root; its level-mates
    # (the base band cut in pieces by a hole) hang from it.
    root = int(np.argmin(np.where(ring_level == ring_level.min(), -count, np.inf)))
    loose = (best_parent < 0) & (np.arange(n_rings) != root)
    best_parent[loose] = root
    has = best_parent >= 0
    edges = np.column_stack([np.flatnonzero(has), best_parent[has]])
    return Skeleton(nodes=nodes, edges=edges, root=root), radius


def _lowest_point_per_ring(ring: np.ndarray, geodesic: np.ndarray, n_rings: int) -> np.ndarray:
    """Index (R,) of the point of smallest geodesic distance in each ring."""
    order = np.lexsort((geodesic, ring))
    first = order[np.r_[True, ring[order[1:]] != ring[order[:-1]]]]
    out = np.zeros(n_rings, dtype=np.int64)
    out[ring[first]] = first
    return out
