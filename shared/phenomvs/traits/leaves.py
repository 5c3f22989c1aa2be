"""Leaf traits of TRAITS.md (length, width, area, insertion, inclination, azimuth) and the fruit count.

    stem = stem_traits(points, label, instance)
    leaves = leaf_traits(points, label, instance, stem)
    leaves["leaves"][0]["length"], leaves["total_leaf_area"], leaves["phyllotaxy_angles"]

Length follows the leaf's own curve skeleton, rooted where the petiole
leaves the stem, to the farthest tip, and ends on the tip's own farthest
point (a skeleton end is a band centroid, centimetres short of it). Width is the second-largest side of
the oriented box of all the leaf's points. Area is the blades' one-sided
area: the thin petiole and rachis are dropped (their neighbourhoods are
linear, not planar), the rest is cut into patches of a few centimetres,
each projected on its own fitted plane and triangulated (2D Delaunay,
triangles with an edge much longer than the local point spacing dropped);
each triangle counts once, in the patch whose centre is nearest to it.
Inclination and azimuth come from the chord of the leaf axis' first 5 cm
from the stem's surface, as the digital twin defines them.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, cKDTree

from phenomvs.cloud.filters import median_spacing, voxel_downsample_indices
from phenomvs.labels import Organ
from phenomvs.skeleton import skeletonize
from phenomvs.skeleton.graph import knn_graph
from phenomvs.traits.stem import StemResult, laplacian_smooth, petiole_line

#: The petiole stretch whose chord gives inclination and azimuth, m.
INCLINATION_CHORD = 0.05
#: Side of the area patches, m.
PATCH = 0.02
#: Radius of the planarity test's neighbourhood, m.
PLANARITY_RADIUS = 0.008
#: A point whose neighbourhood is this linear (second / first eigenvalue) is petiole or rachis.
LINEAR_RATIO = 0.12
#: Pieces of a blade with fewer than this share of its points are strays, not blade.
SHEET_SHARE = 0.01
#: ... but a piece of this many points is blade whatever its share (a leaflet cut off by a hole): strays
#: come one or two together.
SHEET_POINTS = 4
#: ... and a small piece within this many median point spacings of the larger ones is the blade's own sparse
#: patch (the density of a cloud is uneven): strays lie farther off.
SHEET_REACH = 6.0
#: Triangles with an edge longer than this many local point spacings are holes or outside the blade.
EDGE_FACTOR = 5.0


def fruit_count(label: np.ndarray, instance: np.ndarray) -> int:
    """Number of distinct fruit instances (instance > 0 among the fruit points)."""
    label = np.asarray(label).reshape(-1)
    instance = np.asarray(instance).reshape(-1)
    fruit = (label == Organ.FRUIT) & (instance > 0)
    return int(len(np.unique(instance[fruit])))


def leaf_traits(points: np.ndarray, label: np.ndarray, instance: np.ndarray, stem: StemResult) -> dict:
    """Per-leaf traits, leaf_number, total_leaf_area and phyllotaxy_angles.

    Returns ``{"leaves": [{id, node, length, width, area, insertion_height,
    inclination, azimuth}, ...], "leaf_number", "total_leaf_area",
    "phyllotaxy_angles", "warnings"}``; leaves bottom up (by node), metres,
    m² and degrees. A leaf not attached to the stem (no node) has
    ``node``, ``insertion_height``, ``inclination`` and ``azimuth`` None.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    label = np.asarray(label).reshape(-1)
    instance = np.asarray(instance).reshape(-1)
    finite = np.isfinite(points).all(axis=1)
    leaf_mask = finite & (label == Organ.LEAF) & (instance > 0)
    node_of = {leaf: k for k, leaf in enumerate(stem.node_leaf)}
    warnings: list[str] = []
    leaves = []
    for leaf_id in np.unique(instance[leaf_mask]):
        pts = points[leaf_mask & (instance == leaf_id)]
        k = node_of.get(int(leaf_id))
        leaves.append(_one_leaf(int(leaf_id), pts, stem, k, warnings))
    leaves.sort(key=lambda f: (f["node"] is None, f["node"] or 0, f["id"]))
    azimuths = [f["azimuth"] for f in leaves if f["node"] is not None and f["azimuth"] is not None]
    phyllotaxy = (np.diff(np.asarray(azimuths)) % 360.0).tolist() if len(azimuths) > 1 else []
    return {
        "leaves": leaves,
        "leaf_number": len(leaves),
        "total_leaf_area": float(sum(f["area"] for f in leaves)) if leaves else 0.0,
        "phyllotaxy_angles": phyllotaxy,
        "warnings": warnings,
    }


def _one_leaf(leaf_id: int, pts: np.ndarray, stem: StemResult, k: int | None, warnings: list[str]) -> dict:
    width = float(_width(pts))
    area = float(blade_area(pts))
    out = {"id": leaf_id, "node": None, "length": None, "width": width, "area": area,
           "insertion_height": None, "inclination": None, "azimuth": None}
    axis = stem.axis
    if axis is None or len(pts) < 10:
        warnings.append(f"leaf {leaf_id}: too few points or no stem axis for length and angles")
        return out
    line = petiole_line(pts, axis)
    if line is None:
        return out
    centre, u, start = line
    if k is not None:
        node, node_arc = stem.nodes[k], float(stem.node_arcs[k])
    else:
        node_arc = float(axis.project(pts[start : start + 1])[0][0])
        node = axis.at(node_arc)
    # Where the petiole's line leaves the stem surface: the exit point.
    radius = float(axis.radius_at(node_arc))
    exit_point = _exit_point(centre, u, node, radius)
    curve = _leaf_curve(pts, exit_point, u)
    if curve is None or len(curve) < 2:
        # No skeleton (a tiny or broken leaf): angles from the petiole's fitted line, no length.
        warnings.append(f"leaf {leaf_id}: no leaf skeleton, no length")
        length, chord = None, u
    else:
        seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        stop = min(INCLINATION_CHORD, arc[-1])
        chord = np.array([np.interp(stop, arc, curve[:, a]) for a in range(3)]) - curve[0]
        length = float(arc[-1])
    tangent = axis.tangent_at(node_arc)
    n = np.linalg.norm(chord)
    inclination = float(np.degrees(np.arccos(np.clip(chord @ tangent / n, -1.0, 1.0)))) if n > 0 else None
    azimuth = float(np.degrees(np.arctan2(chord[1], chord[0])) % 360.0) if n > 0 else None
    out.update(
        node=None if k is None else k + 1,
        length=length,
        insertion_height=float(node[2]) if k is not None else None,
        inclination=inclination if k is not None else None,
        azimuth=azimuth if k is not None else None,
    )
    return out


def _width(pts: np.ndarray) -> float:
    from phenomvs.geometry import oriented_box_extents

    return float(oriented_box_extents(pts)[1]) if len(pts) >= 3 else 0.0


def _exit_point(centre: np.ndarray, u: np.ndarray, node: np.ndarray, radius: float) -> np.ndarray:
    """The point of the line ``centre + t u`` at ``radius`` from ``node`` on the side of ``u``, roughly."""
    t0 = float((node - centre) @ u)
    base = centre + t0 * u  # the line's point nearest the node
    off = float(np.linalg.norm(base - node))
    extra = np.sqrt(max(radius**2 - off**2, 0.0))
    return base + extra * u


def _leaf_curve(pts: np.ndarray, exit_point: np.ndarray, u: np.ndarray) -> np.ndarray | None:
    """Polyline (K, 3) from the exit point along the leaf's skeleton to the tip farthest from it."""
    if len(pts) < 10:
        return None
    root = int(np.argmin(np.linalg.norm(pts - exit_point, axis=1)))
    sk = skeletonize(pts, method="levelset", root=root, up=u)
    if sk.n_nodes < 2 or len(sk.edges) == 0:
        return None
    r = sk.root if sk.root is not None else int(np.argmin(np.linalg.norm(sk.nodes - exit_point, axis=1)))
    dist, _ = sk.distances_from(r)
    dist = np.where(np.isfinite(dist), dist, -1.0)
    # The tip: the skeleton end farthest from the exit point in space (the terminal leaflet's tip);
    # the ring tree's along-skeleton distances zigzag between leaflets and overshoot.
    ends = np.flatnonzero((sk.degree() == 1) & (dist >= 0))
    if len(ends) == 0:
        ends = np.flatnonzero(dist >= 0)
    tip = int(ends[np.argmax(np.linalg.norm(sk.nodes[ends] - exit_point, axis=1))])
    path = sk.path(r, tip)
    curve = laplacian_smooth(sk.nodes[path])
    # Drop skeleton nodes that lie behind the exit point (inside the stem), then start at the exit point.
    ahead = (curve - exit_point) @ u > 0.0
    first = int(np.argmax(ahead)) if ahead.any() else len(curve) - 1
    # The tip node is the centroid of the last band, short of the leaflet's very tip: end the curve
    # at the farthest of that band's points (those nearest the tip node), when it lies beyond.
    _, owner = cKDTree(sk.nodes).query(pts)
    band = pts[owner == tip]
    tail = []
    if len(band):
        far = band[int(np.argmax(np.linalg.norm(band - exit_point, axis=1)))]
        if np.linalg.norm(far - exit_point) > np.linalg.norm(curve[-1] - exit_point):
            tail = [far]
    return np.vstack([exit_point, curve[first:], *tail])


def blade_area(pts: np.ndarray) -> float:
    """One-sided area (m²) of the leaf blades among a leaf's points (petiole and rachis left out).

    Stray points (pieces of the blade's neighbour graph too small to be
    blade, see :func:`_in_sheets`) are dropped first: the triangle filter
    scales with each point's spacing and would keep their wide triangles.
    Patches: one per occupied PATCH voxel, centred at the points' mean there,
    holding the blade points within 1.25 PATCH of it. All patches' planes are
    fitted at once (batched 3x3 covariances); only the 2D Delaunay
    triangulation runs patch by patch. Triangle filtering (long edges,
    ownership by the nearest patch centre) and the area sum are one array
    operation over every patch's triangles.
    """
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 10:
        return 0.0
    blade = pts[~_linear_mask(pts)]
    blade = blade[_in_sheets(blade)]
    if len(blade) < 3:
        return 0.0
    tree = cKDTree(blade)
    spacing = tree.query(blade, k=2)[0][:, 1]  # (B,) nearest-neighbour distance of each blade point
    keys = np.floor(blade / PATCH).astype(np.int64)
    _, cell = np.unique(keys, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    n_cells = int(cell.max()) + 1
    means = np.column_stack([np.bincount(cell, weights=blade[:, a], minlength=n_cells) for a in range(3)])
    means /= np.bincount(cell, minlength=n_cells)[:, None]
    # Membership as flat (patch, point) pairs: the blade points within 1.25 PATCH of each centre.
    centres = cKDTree(means)
    members = tree.query_ball_point(means, 1.25 * PATCH)
    sizes = np.fromiter((len(m) for m in members), dtype=np.int64, count=n_cells)
    if not (sizes >= 3).any():
        return 0.0
    patch = np.repeat(np.arange(n_cells), sizes)
    point = np.concatenate([np.asarray(m, dtype=np.int64) for m in members])
    # Batched plane fit: per patch mean and covariance, eigenvectors of the two largest spreads.
    count = np.maximum(sizes, 1)[:, None]
    mid = np.column_stack([np.bincount(patch, weights=blade[point, a], minlength=n_cells) for a in range(3)]) / count
    rel = blade[point] - mid[patch]
    cov = np.zeros((n_cells, 3, 3))
    np.add.at(cov, patch, rel[:, :, None] * rel[:, None, :])
    _, vec = np.linalg.eigh(cov)
    basis = vec[:, :, 1:]  # (P, 3, 2): the patch plane
    xy = np.einsum("ni,nij->nj", rel, basis[patch])  # (M, 2) each member in its patch's plane
    starts = np.r_[0, np.cumsum(sizes)]
    triangles = []
    for c in np.flatnonzero(sizes >= 3):
        lo, hi = starts[c], starts[c + 1]
        try:
            tri = Delaunay(xy[lo:hi]).simplices
        except Exception:  # noqa: BLE001  (qhull: collinear or too few points)
            continue
        triangles.append(tri + lo)  # rows into the flat membership
    if not triangles:
        return 0.0
    tri = np.concatenate(triangles)  # (T, 3) rows of the flat membership; all three in one patch
    owner = patch[tri[:, 0]]
    a, b, cc = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    longest = np.max(np.stack([np.linalg.norm(a - b, axis=1), np.linalg.norm(b - cc, axis=1),
                               np.linalg.norm(cc - a, axis=1)], axis=1), axis=1)
    # Triangles with an edge longer than a few local spacings span holes or the blade's outside.
    patch_spacing = np.array([np.median(spacing[point[starts[c]:starts[c + 1]]]) if sizes[c] else 0.0
                              for c in range(n_cells)])
    local_spacing = np.maximum(spacing[point[tri]].max(axis=1), patch_spacing[owner])
    ok = longest <= EDGE_FACTOR * local_spacing
    # Each triangle counts in the patch whose centre is nearest to its centroid (patches overlap).
    _, nearest = centres.query(blade[point[tri]].mean(axis=1))
    ok &= nearest == owner
    cross = (b[:, 0] - a[:, 0]) * (cc[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (cc[:, 0] - a[:, 0])
    return float(0.5 * np.abs(cross[ok]).sum())


def _in_sheets(pts: np.ndarray, share: float = SHEET_SHARE) -> np.ndarray:
    """Points (N,) in pieces of the blade's neighbour graph holding at least ``share`` of its points, or lying
    within SHEET_REACH point spacings of such pieces.

    Stray points (reconstruction outliers, a few stem points) lie apart
    from the blades: their nearest-neighbour spacing is large, so the
    triangle filter, which scales with the spacing, would keep the wide
    triangles that join them to the blade and count area that is not there.
    """
    if len(pts) < 10:
        return np.ones(len(pts), dtype=bool)
    graph = knn_graph(pts, 6, max_edge="spacing")
    _, piece = connected_components(graph, directed=False)
    size = np.bincount(piece)
    kept = size[piece] >= min(max(share * len(pts), 3), SHEET_POINTS)
    if kept.all() or not kept.any():
        return kept
    # Dropping every small piece dropped the sparse patches of real blades too: on the grown twin of
    # tests/test_organs.py the blade areas came out 9.7 % short on average (8.1 % with no pieces dropped).
    spacing = median_spacing(pts)
    near, _ = cKDTree(pts[kept]).query(pts[~kept], distance_upper_bound=SHEET_REACH * spacing)
    kept[np.flatnonzero(~kept)[np.isfinite(near)]] = True
    return kept


def _linear_mask(pts: np.ndarray) -> np.ndarray:
    """Points (N,) whose neighbourhood is a line rather than a sheet: the petiole and rachis.

    Judged on a 2 mm voxel thinning (even density) over balls of PLANARITY_RADIUS,
    wider than the rachis, and carried to every point from its nearest thinned point.
    """
    reps = pts[voxel_downsample_indices(pts, 0.002)]
    if len(reps) < 4:
        return np.zeros(len(pts), dtype=bool)
    tree = cKDTree(reps)
    # All neighbourhoods at once: up to 64 neighbours within the radius, the rest masked out.
    distance, neighbours = tree.query(reps, k=min(64, len(reps)), distance_upper_bound=PLANARITY_RADIUS)
    inside = np.isfinite(distance)
    neighbours = np.where(inside, neighbours, 0)
    weight = inside[:, :, None].astype(np.float64)
    count = inside.sum(axis=1)
    local = reps[neighbours]
    centred = (local - (local * weight).sum(axis=1, keepdims=True) / count[:, None, None]) * weight
    ev = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", centred, centred))
    linear = (count >= 4) & (ev[:, 1] < LINEAR_RATIO * np.maximum(ev[:, 2], 1e-18))
    _, near = tree.query(pts)
    return linear[near]
