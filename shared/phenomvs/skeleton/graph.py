"""Graph building blocks shared by the methods: neighbour graphs, gap bridging, tree pruning."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from phenomvs.skeleton.skeleton import Skeleton

#: Floor on edge weights: csgraph drops explicit zeros, coincident points must stay linked.
_MIN_WEIGHT = 1e-12


def knn_graph(points: np.ndarray, k: int, max_edge: float | str = np.inf, tree: cKDTree | None = None) -> csr_matrix:
    """Symmetric (N, N) sparse graph joining each point to its ``k`` nearest neighbours.

    Edges longer than ``max_edge`` (metres) are left out, so that isolated
    outliers and nearby but separate surfaces stay apart; ``max_edge="spacing"``
    sets the cap from the points themselves: 3x the median nearest-neighbour
    distance, or the median ``k``-th neighbour distance where that is longer
    (sparse patches keep their links). Weights are the Euclidean lengths,
    metres. ``tree``: a KD-tree of ``points`` already built, to reuse.
    """
    n = len(points)
    k = min(k, n - 1)
    if k < 1:
        return csr_matrix((n, n))
    tree = cKDTree(points) if tree is None else tree
    if isinstance(max_edge, str):
        if max_edge != "spacing":
            raise ValueError(f"max_edge must be a length or 'spacing', got {max_edge!r}")
        dist, idx = tree.query(points, k=k + 1)
        cap = max(3.0 * float(np.median(dist[:, 1])), float(np.median(dist[:, -1])))
        dist = np.where(dist < cap, dist, np.inf)
    else:
        dist, idx = tree.query(points, k=k + 1, distance_upper_bound=max_edge)
    dist, idx = dist[:, 1:], idx[:, 1:]  # column 0 is the point itself
    ok = np.isfinite(dist)
    rows = np.broadcast_to(np.arange(n)[:, None], idx.shape)[ok]
    graph = coo_matrix((np.maximum(dist[ok], _MIN_WEIGHT), (rows, idx[ok])), shape=(n, n)).tocsr()
    return graph.maximum(graph.T).tocsr()


def drop_small_components(graph: csr_matrix, min_size: int) -> np.ndarray:
    """Boolean mask (N,) of the points in connected pieces of at least ``min_size`` points.

    The largest piece is always kept, so the mask is never empty.
    """
    _, piece = connected_components(graph, directed=False)
    size = np.bincount(piece)
    keep = size >= min_size
    keep[np.argmax(size)] = True
    return keep[piece]


def bridge_components(points: np.ndarray, graph: csr_matrix, k: int = 16) -> csr_matrix:
    """The graph with the fewest, shortest extra edges that join all its pieces.

    Borůvka rounds: each piece links to the nearest point of another piece,
    which at least halves the number of pieces per round, so holes and
    occlusion gaps are spanned by their shortest chord. A piece whose ``k``
    nearest neighbours are all its own falls back to an exact search.
    """
    n = len(points)
    tree = cKDTree(points)
    k = min(k, n - 1)
    near_dist, near_idx = tree.query(points, k=k + 1)
    near_dist, near_idx = near_dist[:, 1:], near_idx[:, 1:]
    while True:
        n_pieces, piece = connected_components(graph, directed=False)
        if n_pieces <= 1:
            return graph
        # Nearest other-piece neighbour of each point among its k neighbours.
        d = np.where(piece[near_idx] != piece[:, None], near_dist, np.inf)
        col = np.argmin(d, axis=1)
        best_d = d[np.arange(n), col]
        best_j = near_idx[np.arange(n), col]
        # Per piece, the point with the shortest such link.
        order = np.lexsort((best_d, piece))
        first = order[np.r_[True, piece[order[1:]] != piece[order[:-1]]]]
        src, dst, w = [], [], []
        for i in first:
            if np.isfinite(best_d[i]):
                src.append(i), dst.append(best_j[i]), w.append(best_d[i])
                continue
            mine = piece == piece[i]
            others = np.flatnonzero(~mine)
            dd, jj = cKDTree(points[others]).query(points[mine], k=1)
            a = int(np.argmin(dd))
            src.append(np.flatnonzero(mine)[a]), dst.append(others[jj[a]]), w.append(dd[a])
        src, dst = np.asarray(src), np.asarray(dst)
        w = np.maximum(np.asarray(w, dtype=np.float64), _MIN_WEIGHT)
        extra = coo_matrix((np.r_[w, w], (np.r_[src, dst], np.r_[dst, src])), shape=(n, n)).tocsr()
        graph = graph.maximum(extra).tocsr()


def spanning_tree_edges(points: np.ndarray, k: int = 8) -> np.ndarray:
    """Edges (M-1, 2) of a Euclidean minimum spanning tree of ``points`` (M, 3).

    Built on a bridged kNN graph rather than all pairs, which gives the same
    tree in practice at O(M k) cost.
    """
    if len(points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    graph = bridge_components(points, knn_graph(points, k))
    tree = minimum_spanning_tree(graph).tocoo()
    return np.column_stack([tree.row, tree.col]).astype(np.int64)


def prune_twigs(skeleton: Skeleton, min_length: float | np.ndarray, rounds: int = 3) -> Skeleton:
    """The skeleton without terminal branches shorter than ``min_length``; see :func:`twig_mask`."""
    return subset(skeleton, twig_mask(skeleton, min_length, rounds))


def twig_mask(skeleton: Skeleton, min_length: float | np.ndarray, rounds: int = 3) -> np.ndarray:
    """Boolean mask (M,) of the nodes that stay once terminal branches shorter than ``min_length`` (m) go.

    ``min_length`` is one length or one per node (M,), read at the junction
    the twig leaves (so a thick part can prune longer stubs).
    A twig runs from a tip (degree 1) to the first junction (degree >= 3);
    the junction stays. Noise bumps and the ring of the last level set make
    such stubs. The root is never pruned. Repeated ``rounds`` times since
    removing a twig can turn a junction into a plain node.
    """
    per_node = np.broadcast_to(np.asarray(min_length, dtype=np.float64), (skeleton.n_nodes,)).copy()
    n_start = skeleton.n_nodes
    original = np.arange(n_start)
    for _ in range(rounds):
        degree = skeleton.degree()
        neighbours = _neighbour_lists(skeleton)
        drop = np.zeros(skeleton.n_nodes, dtype=bool)
        for tip in np.flatnonzero(degree == 1):
            if tip == skeleton.root:
                continue
            chain, length, prev, node = [tip], 0.0, -1, tip
            limit = float(per_node.max())
            while True:
                nxt = [v for v in neighbours[node] if v != prev]
                if len(nxt) != 1:
                    break
                length += float(np.linalg.norm(skeleton.nodes[nxt[0]] - skeleton.nodes[node]))
                prev, node = node, nxt[0]
                if degree[node] >= 3 or length >= limit or node == skeleton.root:
                    break
                chain.append(node)
            if degree[node] >= 3 and length < per_node[node]:
                drop[chain] = True
        if not drop.any():
            break
        per_node, original = per_node[~drop], original[~drop]
        skeleton = subset(skeleton, ~drop)
    keep = np.zeros(n_start, dtype=bool)
    keep[original] = True
    return keep


def smooth_chains(skeleton: Skeleton, iterations: int = 5, weight: float = 0.5) -> Skeleton:
    """The skeleton with its degree-2 nodes moved toward their neighbours' mean (Laplacian smoothing).

    Ends and junctions stay put, so lengths of straight runs are kept
    while zigzags between incompletely contracted samples straighten out.
    """
    nodes = skeleton.nodes.copy()
    m = len(nodes)
    degree = skeleton.degree()
    inner = degree == 2
    e = skeleton.edges
    for _ in range(iterations):
        total = np.zeros((m, 3))
        np.add.at(total, e[:, 0], nodes[e[:, 1]])
        np.add.at(total, e[:, 1], nodes[e[:, 0]])
        mean = total / np.maximum(degree, 1)[:, None]
        nodes[inner] += weight * (mean[inner] - nodes[inner])
    return Skeleton(nodes=nodes, edges=e, root=skeleton.root, method=skeleton.method)


def subset(skeleton: Skeleton, keep: np.ndarray) -> Skeleton:
    """The skeleton restricted to the nodes ``keep`` (boolean mask, M), edges renumbered."""
    new_index = np.cumsum(keep) - 1
    e = skeleton.edges
    e = e[keep[e[:, 0]] & keep[e[:, 1]]]
    root = None if skeleton.root is None or not keep[skeleton.root] else int(new_index[skeleton.root])
    return Skeleton(nodes=skeleton.nodes[keep], edges=new_index[e], root=root, method=skeleton.method)


def _neighbour_lists(skeleton: Skeleton) -> list[list[int]]:
    out: list[list[int]] = [[] for _ in range(skeleton.n_nodes)]
    for a, b in skeleton.edges.tolist():
        out[a].append(b)
        out[b].append(a)
    return out


def root_index(points: np.ndarray, root: np.ndarray | int | None, up: np.ndarray) -> int:
    """Index of the root point: the lowest along ``up`` by default, or the nearest to a given (3,) point."""
    if root is None:
        return int(np.argmin(points @ up))
    if np.ndim(root) == 0:
        return int(root)
    return int(np.argmin(np.linalg.norm(points - np.asarray(root, dtype=np.float64), axis=1)))
