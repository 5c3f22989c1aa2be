"""Main-stem traits of TRAITS.md from labelled points in the gravity frame.

    res = stem_traits(points, label, instance)
    res.node_number, res.internode_lengths, res.stem_length, res.stem_diameters

The stem axis is the main path (base to apex) of the curve skeleton of the
stem points. Nodes are not the skeleton's forks (the stem label holds no
petiole, and a fork sits 1-1.5 cm off anyway): each leaf's petiole axis is
fitted as a line through the leaf points within a few centimetres of the
stem's surface and the node is that line's closest approach to the stem
axis, as the digital twin defines a node (where a petiole's axis meets the
stem axis). One node per leaf instance, bottom up; the stem base is no node.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from phenomvs.labels import Organ
from phenomvs.skeleton import Skeleton, skeletonize
from phenomvs.skeleton.graph import knn_graph

#: Petiole stretch (m, geodesic from its point nearest the stem) fitted as the petiole's initial line.
PETIOLE_FIT = 0.025
#: Resampling step of the stem axis polyline, m.
AXIS_STEP = 0.001
#: Width of the geodesic bands along a petiole, m.
BAND = 0.0025
#: Leaf points this much farther from the stem's surface than the nearest one may still be the petiole's base, m.
ATTACH_TOLERANCE = 0.003


@dataclass
class StemAxis:
    """The main stem's axis: a polyline from the base up, and its radius along it."""

    points: np.ndarray  #: (K, 3) m, base first
    arc: np.ndarray  #: (K,) arc length from the base, m
    radius: np.ndarray  #: (K,) stem radius estimated along the axis, m

    def __post_init__(self) -> None:
        self._tree = cKDTree(self.points)

    @property
    def length(self) -> float:
        return float(self.arc[-1]) if len(self.arc) else 0.0

    def at(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        return np.stack([np.interp(s, self.arc, self.points[:, a]) for a in range(3)], axis=-1)

    def tangent_at(self, s: float, half: float = 0.01) -> np.ndarray:
        """Unit tangent (3,) at arc ``s``, a chord over +-``half`` metres, pointing up the stem."""
        lo, hi = max(s - half, 0.0), min(s + half, self.length)
        if hi - lo < 1e-9:
            lo, hi = 0.0, self.length
        t = self.at(hi) - self.at(lo)
        n = np.linalg.norm(t)
        return t / n if n > 0 else np.array([0.0, 0.0, 1.0])

    def radius_at(self, s: np.ndarray | float) -> np.ndarray:
        return np.interp(s, self.arc, self.radius)

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc position (N,) of the nearest axis point and the distance (N,) to the axis, m."""
        d, i = self._tree.query(np.asarray(pts, dtype=np.float64).reshape(-1, 3))
        return self.arc[i], d


@dataclass
class StemResult:
    """What :func:`stem_traits` measures; lengths in metres, bottom to top."""

    node_number: int
    internode_lengths: list[float]
    internode_length_mean: float | None
    stem_length: float | None
    stem_diameters: list[float]
    nodes: np.ndarray  #: (n, 3) node positions on the stem axis, bottom up
    node_leaf: list[int]  #: leaf instance of each node
    node_arcs: np.ndarray  #: (n,) arc position of each node on the axis
    axis: StemAxis | None
    skeleton: Skeleton | None
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "node_number": self.node_number,
            "internode_lengths": list(self.internode_lengths),
            "internode_length_mean": self.internode_length_mean,
            "stem_length": self.stem_length,
            "stem_diameters": list(self.stem_diameters),
            "node_positions": np.asarray(self.nodes).tolist(),
            "stem_axis": [] if self.axis is None else self.axis.points.tolist(),
            "warnings": list(self.warnings),
        }


def stem_traits(points: np.ndarray, label: np.ndarray, instance: np.ndarray,
                skeleton_method: str = "levelset") -> StemResult:
    """Node number, internodes, stem length and diameters of the main stem.

    Parameters
    ----------
    points : (N, 3) m, gravity frame (z up)
    label : (N,) organ codes (:class:`~phenomvs.labels.Organ`)
    instance : (N,) organ instance (leaf k = instance k)
    skeleton_method : passed to :func:`~phenomvs.skeleton.skeletonize`
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    label = np.asarray(label).reshape(-1)
    instance = np.asarray(instance).reshape(-1)
    if not (len(points) == len(label) == len(instance)):
        raise ValueError("points, label and instance need the same length")
    finite = np.isfinite(points).all(axis=1)
    stem_pts = points[finite & (label == Organ.STEM)]
    if len(stem_pts) < 10:
        return _empty(["too few stem points for a stem skeleton"])

    skeleton = skeletonize(stem_pts, method=skeleton_method)
    axis = _main_axis(skeleton, stem_pts)
    if axis is None:
        return _empty(["the stem skeleton has no main path"], skeleton)

    leaf_mask = finite & (label == Organ.LEAF) & (instance > 0)
    found: list[tuple[float, int, np.ndarray]] = []
    for leaf_id in np.unique(instance[leaf_mask]):
        pts = points[leaf_mask & (instance == leaf_id)]
        node = petiole_node(pts, axis)
        if node is not None:
            found.append((node[0], int(leaf_id), node[1]))
    warnings: list[str] = []
    if not found:
        warnings.append("no leaf met the stem: no nodes")
    found.sort(key=lambda f: f[0])
    arcs = np.array([f[0] for f in found], dtype=np.float64)
    nodes = np.array([f[2] for f in found], dtype=np.float64).reshape(-1, 3)
    internodes = np.linalg.norm(np.diff(nodes, axis=0), axis=1) if len(nodes) > 1 else np.zeros(0)
    middles = 0.5 * (arcs[1:] + arcs[:-1])
    slabs = 0.5 * np.diff(arcs)
    diameters = [_diameter(stem_pts, axis, m, min(0.01, max(0.5 * h, 0.002))) for m, h in zip(middles, slabs)]
    return StemResult(
        node_number=len(nodes),
        internode_lengths=internodes.tolist(),
        internode_length_mean=float(internodes.mean()) if len(internodes) else None,
        stem_length=float(internodes.sum()) if len(internodes) else None,
        stem_diameters=[float(d) for d in diameters],
        nodes=nodes,
        node_leaf=[f[1] for f in found],
        node_arcs=arcs,
        axis=axis,
        skeleton=skeleton,
        warnings=warnings,
    )


def _empty(warnings: list[str], skeleton: Skeleton | None = None) -> StemResult:
    return StemResult(0, [], None, None, [], np.zeros((0, 3)), [], np.zeros(0), None, skeleton, warnings)


def _main_axis(skeleton: Skeleton, stem_pts: np.ndarray) -> StemAxis | None:
    """The main path from the lowest node, resampled every millimetre, with the stem radius along it."""
    if skeleton.n_nodes < 2 or len(skeleton.edges) == 0:
        return None
    root = skeleton.lowest_node()
    path = skeleton.path(root, skeleton.longest_path(root)[-1]) if skeleton.n_nodes > 1 else np.array([root])
    poly = skeleton.nodes[path]
    if len(poly) < 2:
        return None
    if poly[0, 2] > poly[-1, 2]:
        poly = poly[::-1]
    poly = laplacian_smooth(poly)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.r_[True, seg > 1e-9]
    poly, arc = poly[keep], arc[keep]
    if len(poly) < 2:
        return None
    s = np.arange(0.0, arc[-1] + 0.5 * AXIS_STEP, AXIS_STEP)
    s[-1] = min(s[-1], arc[-1])
    dense = np.stack([np.interp(s, arc, poly[:, a]) for a in range(3)], axis=1)
    axis = StemAxis(dense, s, np.zeros(len(s)))
    # Radius along the axis: per 1 cm bin the median distance of the stem points, interpolated.
    s_pts, d_pts = axis.project(stem_pts)
    bins = np.arange(0.0, s[-1] + 0.01, 0.01)
    which = np.clip(np.searchsorted(bins, s_pts, side="right") - 1, 0, max(len(bins) - 1, 0))
    centres, radii = [], []
    for b in range(len(bins)):
        sel = which == b
        if sel.sum() >= 5:
            centres.append(float(np.median(s_pts[sel])))
            radii.append(float(np.median(d_pts[sel])))
    if centres:
        axis.radius = np.interp(s, centres, radii)
    else:
        axis.radius = np.full(len(s), float(np.median(d_pts)))
    return axis


def laplacian_smooth(poly: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Laplacian smoothing of a polyline's inner vertices (its ends stay)."""
    p = poly.copy()
    for _ in range(iterations):
        if len(p) < 3:
            break
        p[1:-1] = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return p


def petiole_line(leaf_pts: np.ndarray, axis: StemAxis, reach: float = PETIOLE_FIT
                 ) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The petiole's initial line: a point (3,), a unit direction (3,) pointing away from the stem,
    and the index of the leaf point nearest the stem's surface; None when the leaf is too small.

    The leaf points are sorted into bands of equal geodesic distance from
    the ones at the stem's surface round the petiole's base (see
    :func:`attachment_index`); the bands' centroids follow the petiole's
    axis until the blades begin (a band much wider than the first ones),
    and the line is fitted through those centroids.
    """
    if len(leaf_pts) < 5:
        return None
    s, d = axis.project(leaf_pts)
    gap = d - axis.radius_at(s)
    graph = knn_graph(leaf_pts, min(8, len(leaf_pts) - 1))
    start = attachment_index(gap, leaf_pts)
    sources = np.flatnonzero((gap <= gap[start] + BAND) & (np.linalg.norm(leaf_pts - leaf_pts[start], axis=1) < 0.01))
    geo = dijkstra(graph, directed=False, indices=sources, min_only=True, limit=1.5 * reach)
    ok = np.isfinite(geo) & (geo <= reach)
    level = np.floor(geo[ok] / BAND).astype(np.int64)
    pts = leaf_pts[ok]
    centroids, spreads, counts = [], [], []
    for lv in range(int(level.max()) + 1 if len(level) else 0):
        sel = pts[level == lv]
        if len(sel) < 3:
            continue
        cen = sel.mean(axis=0)
        centroids.append(cen)
        spreads.append(float(np.sqrt(((sel - cen) ** 2).sum(axis=1).mean())))
        counts.append(len(sel))
    if len(centroids) >= 2:
        spreads_a = np.asarray(spreads)
        base = float(np.median(spreads_a[: min(3, len(spreads_a))]))
        wide = np.flatnonzero(spreads_a > max(2.5 * base, base + 0.004))
        keep = len(spreads_a) if len(wide) == 0 else max(int(wide[0]), 2)
        cen = np.asarray(centroids[:keep])
    else:
        cen = pts if len(pts) >= 2 else leaf_pts
    centre = cen.mean(axis=0)
    _, _, vt = np.linalg.svd(cen - centre, full_matrices=False)
    u = vt[0]
    # Away from the stem: along u the distance to the axis grows.
    _, dc = axis.project(cen)
    t = (cen - centre) @ u
    if float(np.sum(t * (dc - dc.mean()))) < 0.0:
        u = -u
    return centre, u, start


def attachment_index(gap: np.ndarray, leaf_pts: np.ndarray, tolerance: float = ATTACH_TOLERANCE) -> int:
    """Index of the leaf point (of ``leaf_pts`` (N, 3), m) where the petiole joins the stem.

    ``gap`` (N,) is each point's distance to the stem's surface, m. The
    point nearest the surface is not always the petiole's base: a drooping
    blade can come closer to the stem lower down. The petiole's base is an
    end of the leaf: of the points within ``tolerance`` of the closest
    approach, the one geodesically farthest from the leaf's far end (the end
    of a longest geodesic path that lies farther from the stem) is taken;
    a blade touching the stem lies in the middle of the leaf's geodesic span.
    The geodesics run on a spacing-capped neighbour graph, within the piece
    of the nearest point that is no stray: stray points (outliers, a few stem
    points labelled leaf) make pieces of their own and are never the base.
    """
    nearest = int(np.argmin(gap))
    if len(leaf_pts) < 10:
        return nearest
    graph = knn_graph(leaf_pts, min(8, len(leaf_pts) - 1), max_edge="spacing")
    _, piece = connected_components(graph, directed=False)
    size = np.bincount(piece)
    # Stray points (a few stem points, outliers) make pieces of their own: never the attachment.
    solid = size[piece] >= min(max(0.01 * len(leaf_pts), 3), 30)
    if not solid.any():
        return nearest
    nearest = int(np.flatnonzero(solid)[np.argmin(gap[solid])])
    own = piece == piece[nearest]
    near = np.flatnonzero(own & (gap <= gap[nearest] + tolerance))
    if len(near) < 2 or own.sum() < 10:
        return nearest
    geo = dijkstra(graph, directed=False, indices=nearest)
    # Two sweeps give the ends of a longest geodesic path; the far end is the one off the stem.
    a = int(np.argmax(np.where(own & np.isfinite(geo), geo, -1.0)))
    geo_a = dijkstra(graph, directed=False, indices=a)
    b = int(np.argmax(np.where(own & np.isfinite(geo_a), geo_a, -1.0)))
    geo_far = geo_a if gap[a] >= gap[b] else dijkstra(graph, directed=False, indices=b)
    return int(near[np.argmax(np.where(np.isfinite(geo_far[near]), geo_far[near], -1.0))])


def petiole_node(leaf_pts: np.ndarray, axis: StemAxis) -> tuple[float, np.ndarray] | None:
    """(arc position, (3,) position) of the node of a leaf: its petiole line's closest approach to the axis."""
    line = petiole_line(leaf_pts, axis)
    if line is None:
        return None
    centre, u, start = line
    s0, _ = axis.project(leaf_pts[start : start + 1])
    # Closest approach of the line to the axis, searched on the axis within a few cm of the attachment.
    window = (axis.arc >= s0[0] - 0.05) & (axis.arc <= s0[0] + 0.05)
    a_pts = axis.points[window]
    rel = a_pts - centre
    along = rel @ u
    perp = np.linalg.norm(rel - along[:, None] * u, axis=1)
    k = int(np.argmin(perp))
    # Refine between the neighbouring axis samples (a parabola through the three distances).
    if 0 < k < len(perp) - 1:
        y0, y1, y2 = perp[k - 1], perp[k], perp[k + 1]
        den = y0 - 2.0 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den > 1e-15 else 0.0
        off = float(np.clip(off, -1.0, 1.0))
    else:
        off = 0.0
    arc_k = float(axis.arc[window][k] + off * AXIS_STEP)
    arc_k = float(np.clip(arc_k, 0.0, axis.length))
    # A petiole nearly parallel to the stem meets it nowhere well: fall back to the attachment's projection.
    cos = abs(float(u @ axis.tangent_at(arc_k)))
    if cos > 0.985:
        arc_k = float(s0[0])
    return arc_k, axis.at(arc_k)


def _diameter(stem_pts: np.ndarray, axis: StemAxis, s: float, half: float) -> float:
    """Stem diameter at arc ``s``: circle fitted to the slab's points across the axis, else 2 x median radius."""
    s_pts, d_pts = axis.project(stem_pts)
    sel = np.abs(s_pts - s) <= half
    if sel.sum() < 8:
        return float(2.0 * axis.radius_at(s))
    centre = axis.at(s)
    t = axis.tangent_at(s)
    a = np.cross(t, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(t, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(t, a)
    rel = stem_pts[sel] - centre
    xy = np.column_stack([rel @ a, rel @ b])
    median_d = float(2.0 * np.median(d_pts[sel]))
    # Kasa circle fit: x^2 + y^2 = 2 cx x + 2 cy y + c.
    m = np.column_stack([2.0 * xy, np.ones(len(xy))])
    rhs = (xy**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(m, rhs, rcond=None)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if r2 <= 0:
        return median_d
    fit_d = float(2.0 * np.sqrt(r2))
    # Trust the fit only near the median (a partly seen stem makes the fit unstable).
    return fit_d if 0.6 * median_d <= fit_d <= 1.6 * median_d else median_d
