"""The skeleton container: a graph of 3D nodes, and the tree queries traits need."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra


@dataclass
class Skeleton:
    """A curve skeleton: nodes joined by straight edges.

    Attributes
    ----------
    nodes : (M, 3) float64, metres
    edges : (E, 2) int64, indices into ``nodes``, each undirected edge once
    root : index of the node the skeleton grows from (the base), or None
    method : name of the method that made it ("" if built by hand)
    """

    nodes: np.ndarray
    edges: np.ndarray
    root: int | None = None
    method: str = ""

    def __post_init__(self) -> None:
        self.nodes = np.ascontiguousarray(self.nodes, dtype=np.float64).reshape(-1, 3)
        edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2)
        if len(edges) and (edges.min() < 0 or edges.max() >= len(self.nodes)):
            raise ValueError("an edge refers to a node that does not exist")
        # One row per undirected edge, smaller index first, no self-loops.
        edges = np.sort(edges, axis=1)
        edges = edges[edges[:, 0] != edges[:, 1]]
        self.edges = np.unique(edges, axis=0) if len(edges) else edges
        if self.root is not None:
            self.root = int(self.root)

    # ------------------------------------------------------------ structure
    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def edge_lengths(self) -> np.ndarray:
        """Length (E,) of each edge, metres."""
        return np.linalg.norm(self.nodes[self.edges[:, 0]] - self.nodes[self.edges[:, 1]], axis=1)

    @property
    def total_length(self) -> float:
        """Sum of the edge lengths, metres."""
        return float(self.edge_lengths().sum())

    def adjacency(self) -> csr_matrix:
        """Symmetric (M, M) sparse matrix of edge lengths (metres); absent edges are absent entries."""
        m = self.n_nodes
        # A tiny floor keeps zero-length edges (coincident nodes) as edges for csgraph.
        w = np.maximum(self.edge_lengths(), 1e-12)
        i, j = self.edges[:, 0], self.edges[:, 1]
        return csr_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(m, m))

    def degree(self) -> np.ndarray:
        """Number of edges (M,) at each node."""
        return np.bincount(self.edges.ravel(), minlength=self.n_nodes)

    def junctions(self) -> np.ndarray:
        """Indices of the nodes of degree >= 3 (branch points)."""
        return np.flatnonzero(self.degree() >= 3)

    def endpoints(self) -> np.ndarray:
        """Indices of the nodes of degree 1 (tips, and the base)."""
        return np.flatnonzero(self.degree() == 1)

    def components(self) -> tuple[int, np.ndarray]:
        """Number of connected pieces and the piece (M,) of each node."""
        if self.n_nodes == 0:
            return 0, np.zeros(0, dtype=np.int64)
        return connected_components(self.adjacency(), directed=False)

    # ---------------------------------------------------------------- paths
    def distances_from(self, source: int) -> tuple[np.ndarray, np.ndarray]:
        """Along-skeleton distance (M,) from ``source`` (metres, inf where unreachable) and predecessors (M,)."""
        dist, pred = dijkstra(self.adjacency(), directed=False, indices=int(source), return_predecessors=True)
        return dist, pred

    def path(self, start: int, end: int) -> np.ndarray:
        """Node indices of the shortest path from ``start`` to ``end``, both included.

        Raises ValueError if the two nodes are in different pieces.
        """
        dist, pred = self.distances_from(start)
        if not np.isfinite(dist[end]):
            raise ValueError(f"nodes {start} and {end} are not connected")
        return _walk_back(pred, int(start), int(end))

    def path_length(self, path: np.ndarray) -> float:
        """Length (metres) of the polyline through the nodes ``path`` (K,)."""
        pts = self.nodes[np.asarray(path, dtype=np.int64)]
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0

    def longest_path(self, source: int | None = None) -> np.ndarray:
        """Node indices (K,) of the longest shortest path.

        With ``source`` (e.g. ``self.root``) it ends at the node farthest from
        it along the skeleton; without, it is the skeleton's diameter within
        its largest piece (two sweeps, exact on a tree).
        """
        if self.n_nodes == 0:
            return np.zeros(0, dtype=np.int64)
        if source is None:
            n, piece = self.components()
            biggest = np.argmax(np.bincount(piece))
            source = self._farthest(int(np.flatnonzero(piece == biggest)[0]))[0]
        end, pred = self._farthest(int(source))
        return _walk_back(pred, int(source), end)

    def _farthest(self, source: int) -> tuple[int, np.ndarray]:
        dist, pred = self.distances_from(source)
        dist = np.where(np.isfinite(dist), dist, -1.0)
        return int(np.argmax(dist)), pred

    def lowest_node(self, up: np.ndarray = (0.0, 0.0, 1.0)) -> int:
        """Index of the node lowest along ``up`` (3,)."""
        return int(np.argmin(self.nodes @ np.asarray(up, dtype=np.float64)))

    # ------------------------------------------------------------------ I/O
    def as_dict(self) -> dict:
        """A JSON-ready description (metres)."""
        return {
            "method": self.method,
            "nodes": self.nodes.tolist(),
            "edges": self.edges.tolist(),
            "root": self.root,
            "total_length": self.total_length,
            "n_junctions": int(len(self.junctions())),
            "n_endpoints": int(len(self.endpoints())),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Skeleton":
        """The inverse of :meth:`as_dict` (derived entries are ignored)."""
        return cls(
            nodes=np.asarray(data["nodes"], dtype=np.float64).reshape(-1, 3),
            edges=np.asarray(data["edges"], dtype=np.int64).reshape(-1, 2),
            root=data.get("root"),
            method=data.get("method", ""),
        )


def _walk_back(pred: np.ndarray, start: int, end: int) -> np.ndarray:
    """Node indices from ``start`` to ``end`` following a predecessor array (csgraph's, -9999 = none)."""
    out = [end]
    while out[-1] != start:
        out.append(int(pred[out[-1]]))
        if out[-1] < 0:
            raise ValueError("no path")
    return np.asarray(out[::-1], dtype=np.int64)
