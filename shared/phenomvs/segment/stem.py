"""The main stem: a base-to-apex path through the plant's skeleton, refitted as a tube of varying radius."""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from phenomvs.skeleton import Skeleton, skeletonize

#: A bend of the path's top away from the stem's course (degrees) that marks the youngest leaf.
APEX_KINK = 12.0
#: The stretch of stem (m, arc length) below a bend whose direction is the stem's course.
APEX_COURSE = 0.02
#: The youngest leaf leaves the stem this far below the path's top at most (m), and at least APEX_MIN_LEAF.
APEX_SEARCH = 0.06
APEX_MIN_LEAF = 0.01
#: How far the stem is carried straight on past the bend (m); the tube fit trims it where the stem ends.
APEX_STUB = 0.025
#: The ground, for the stem's foot: the skeleton's nodes this close to its lowest, m.
BASE_BAND = 0.02
#: A stem's walk leaves the ground within this much of its length, m.
BASE_RUN = 0.05


def stem_path(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Polyline (P, 3) of the main stem, base first, from a level-set skeleton of the whole plant, and the
    arc length (m) from which it is carried on straight past a youngest leaf (inf where it is not).

    From the root the walk follows, at every junction, the branch that carries
    the most skeleton length above it: the main stem bears every higher leaf,
    so its subtree outweighs any leaf's (the longest path would end in a leaf).
    The walk starts from the stem's foot (:func:`walk_from_stem_foot`); its
    top is then straightened (:func:`straighten_apex`).
    """
    sk = skeletonize(points, method="levelset")
    root = sk.root if sk.root is not None else sk.lowest_node()
    return straighten_apex(sk.nodes[walk_from_stem_foot(sk, root)])


def walk_from_stem_foot(sk: Skeleton, root: int) -> np.ndarray:
    """Node indices (P,) of the stem's walk (:func:`_heaviest_walk`) on ``sk``, from ``root`` or, where the walk
    from there creeps along the ground, from the foot of the stem.

    The skeleton grows from the plant's lowest point, which is not always the
    stem's foot: a pot's rim or a soil crust that a drooping leaf touches
    comes into the isolated plant with it, and the walk from there runs round
    the rim and up the leaf before it meets the stem (on the twins: 40 cm
    round a rim 1.4 cm up). A stem rises from its foot: its walk leaves the
    ground (BASE_BAND above the lowest node) within centimetres. Where the
    walk from ``root`` stays on the ground for more than BASE_RUN of its
    length, each low piece of the skeleton is tried from its lowest node, and
    the walk that leaves the ground soonest is the stem's.
    """
    walk = _heaviest_walk(sk, root)
    ground = float(sk.nodes[:, 2].min()) + BASE_BAND
    creep = _ground_run(sk.nodes[walk], ground)
    if creep <= BASE_RUN:
        return walk
    low = np.flatnonzero(sk.nodes[:, 2] <= ground)
    _, piece = connected_components(sk.adjacency()[low][:, low], directed=False)
    for p in np.unique(piece):
        members = low[piece == p]
        foot = int(members[np.argmin(sk.nodes[members, 2])])
        other = _heaviest_walk(sk, foot)
        run = _ground_run(sk.nodes[other], ground)
        if run < creep:
            walk, creep = other, run
    return walk


def _ground_run(path: np.ndarray, ground: float) -> float:
    """Length (m) of the polyline ``path`` (P, 3) from its start to where it first rises above ``ground`` (z, m)."""
    above = np.flatnonzero(path[:, 2] > ground)
    end = int(above[0]) if len(above) else len(path) - 1
    return float(np.linalg.norm(np.diff(path[: end + 1], axis=0), axis=1).sum())


def straighten_apex(path: np.ndarray) -> tuple[np.ndarray, float]:
    """The stem's polyline (P, 3), base first, with a youngest leaf at its top replaced by the stem's course,
    and the arc length (m) where that straight stub begins (inf where the path is left as it is).

    The stem ends in a short, straight stub above its top node; the youngest
    leaf stands up beside it, 12-40 degrees off, and is longer and heavier, so
    the skeleton's level sets, which cannot part the two within a centimetre of
    each other, run on into the leaf: the tube round that path would swallow
    it and the plant would lose its top node. Where the path's last
    APEX_SEARCH metres turn away from the course of the APEX_COURSE metres
    below by more than APEX_KINK degrees (the sharpest such turn, at least
    APEX_MIN_LEAF below the top), the path above the turn is dropped and the
    stem carried APEX_STUB metres straight on; the tube fit
    (:func:`fit_stem`) ends it where its points end. A stem's own gentle
    bends turn a few degrees over such lengths.
    """
    if len(path) < 3:
        return path, np.inf
    step = 0.002
    dense, arc = resample(path, step)
    top = arc[-1]
    kinks = np.flatnonzero((arc >= max(top - APEX_SEARCH, APEX_COURSE)) & (arc <= top - APEX_MIN_LEAF))
    if not len(kinks):
        return path, np.inf
    below = dense[kinks] - dense[np.searchsorted(arc, arc[kinks] - APEX_COURSE)]
    above = dense[-1] - dense[kinks]
    below /= np.linalg.norm(below, axis=1, keepdims=True) + 1e-12
    above /= np.linalg.norm(above, axis=1, keepdims=True) + 1e-12
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", below, above), -1.0, 1.0)))
    best = int(np.argmax(angle))
    if angle[best] < APEX_KINK:
        return path, np.inf
    k = kinks[best]
    stub = dense[k] + np.outer(np.arange(1, int(np.ceil(APEX_STUB / step)) + 1) * step, below[best])
    # The path's own vertices below the bend, so that the stem below it is fitted as before.
    vertex_arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    return np.vstack([path[vertex_arc < arc[k]], dense[k], stub]), float(arc[k])


#: At a junction, a branch this many times as heavy as any other carries the rest of the stem (on the twins'
#: seedlings 1.8-2.7 x at the lowest leaf; near the apex the stem's stub and youngest leaf are often the lighter).
OUTWEIGH = 1.5
#: The walk's last nodes below a junction that the joining petiole pulls aside (level sets), not the stem's way.
SETTLE = 2


def _heaviest_walk(sk: Skeleton, root: int, share: float = 0.35, look: int = 4) -> np.ndarray:
    """Node indices (P,) of the walk up ``sk`` from ``root``: at every junction the child carrying the most
    skeleton length above it, or, among children within ``share`` of the heaviest, the one whose first ``look``
    nodes go on most nearly the way the stem went.

    The way the stem went is the walk's last ``look`` nodes. But the level
    sets that hold a petiole's base as well as the stem have their centroid
    pulled towards the petiole: the walk's last nodes below a junction lean
    into the leaf (on the twins' seedlings the junction by 3-6 mm), and seen
    along that lean the leaf looks the straighter way on (the walk climbed
    the lowest leaf, and the plant above it was lost). So a child OUTWEIGH
    times as heavy as any other, which carries the stem's higher leaves, is
    taken when it is the straighter seen along the way the stem went SETTLE
    nodes further down, below the lean. Near the apex the stem's stub and
    youngest leaf are no heavier than the next leaf, and the walk keeps its
    way as seen at the junction (:func:`straighten_apex` then ends it).
    """
    adj = sk.adjacency()
    order, pred = breadth_first_order(adj, root, directed=False, return_predecessors=True)
    length = np.zeros(sk.n_nodes)
    has = pred >= 0
    length[has] = np.linalg.norm(sk.nodes[has] - sk.nodes[pred[has]], axis=1)
    weight = length.copy()
    for v in order[::-1]:  # children before parents
        if pred[v] >= 0:
            weight[pred[v]] += weight[v]
    children: list[list[int]] = [[] for _ in range(sk.n_nodes)]
    for v in order[1:]:
        children[pred[v]].append(int(v))

    def way(path: list[int], settle: int) -> np.ndarray:
        """Unit direction (3,) the stem went, over ``look`` nodes ending ``settle`` nodes below the walk's last."""
        below = path[max(0, len(path) - 1 - settle)]
        back = sk.nodes[below] - sk.nodes[path[max(0, len(path) - 1 - settle - look)]]
        back = back / (np.linalg.norm(back) + 1e-12) + np.array([0.0, 0.0, 1.0])
        return back / np.linalg.norm(back)

    def stretch(c: int, path: list[int]) -> np.ndarray:
        """From the walk's last node to the end of child ``c``'s first stretch (3,): ``look`` nodes, or up to
        its next junction, where following the heavier child could already turn into the next leaf up."""
        v, n = c, 0
        while len(children[v]) == 1 and n < look:
            v = children[v][0]
            n += 1
        return sk.nodes[v] - sk.nodes[path[-1]]

    path = [int(root)]
    while children[path[-1]]:
        kids = children[path[-1]]
        heavy = max(weight[c] for c in kids)
        cands = [c for c in kids if weight[c] >= share * heavy]
        if len(cands) == 1:
            path.append(cands[0])
            continue
        ahead = {c: stretch(c, path) for c in cands}
        heaviest = max(cands, key=lambda c: weight[c])
        carries = all(weight[heaviest] >= OUTWEIGH * weight[c] for c in cands if c != heaviest)
        if carries and _straightest(ahead, way(path, SETTLE)) == heaviest:
            path.append(heaviest)
        else:  # comparable branches (near the apex): keep going the way the stem went
            path.append(_straightest(ahead, way(path, 0)))
    return np.asarray(path, dtype=np.int64)


def _straightest(ahead: dict[int, np.ndarray], back: np.ndarray) -> int:
    """The key of ``ahead`` (branch: its first stretch (3,)) whose stretch is most nearly along ``back`` (3,, unit)."""
    return max(ahead, key=lambda c: float(ahead[c] @ back / (np.linalg.norm(ahead[c]) + 1e-12)))


def resample(polyline: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (Q, 3) every ``step`` metres along a polyline and their arc length (Q,)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    if s[-1] <= 0:
        return polyline[:1].copy(), np.zeros(1)
    q = np.arange(0.0, s[-1] + step * 0.5, step)
    return np.column_stack([np.interp(q, s, polyline[:, a]) for a in range(3)]), q


def smooth_polyline(polyline: np.ndarray, window: int) -> np.ndarray:
    """Moving-average smoothing (ends kept in place)."""
    if len(polyline) < 3 or window < 2:
        return polyline
    pad = window // 2
    padded = np.vstack([np.repeat(polyline[:1], pad, 0), polyline, np.repeat(polyline[-1:], pad, 0)])
    kernel = np.ones(window) / window
    out = np.column_stack([np.convolve(padded[:, a], kernel, mode="valid")[: len(polyline)] for a in range(3)])
    out[0], out[-1] = polyline[0], polyline[-1]
    return out


def running_median(values: np.ndarray, window: int) -> np.ndarray:
    """Median of each ``window``-long run (NaNs ignored; NaN where a window has no value)."""
    n = len(values)
    half = window // 2
    idx = np.clip(np.arange(n)[:, None] + np.arange(-half, half + 1)[None, :], 0, n - 1)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(values[idx], axis=1)


#: A stem slice's radius may exceed the median radius of the SWELL_REACH metres of stem below it this many times.
SWELL_FACTOR = 1.3
SWELL_REACH = 0.02
#: A young leaf the tube has run on into: LEAF_SLICES or more slices up to the top, each over LEAF_SWELL x the
#: stem's radius below, most of them flatter than LEAF_FLATNESS (:func:`_leaf_at_top`).
LEAF_SWELL = 1.2
LEAF_FLATNESS = 3.0
LEAF_SLICES = 4
#: ... and at most LEAF_REACH m of them (on the twins 1.6-2.4 cm): a stretch of a sparse, one-sided stem can be as
#: wide and flat, and far longer.
LEAF_REACH = 0.03


def no_upward_swelling(radius: np.ndarray, window: int, start: int = 1, factor: float = SWELL_FACTOR) -> np.ndarray:
    """Radii (Q,) along the axis, base first, from slice ``start`` up each capped at ``factor`` x the median
    of the ``window`` slices below it, and at the radius of the slice below ``start``.

    The stub that :func:`straighten_apex` carries on past a bend is the
    stem's course, not a path through points: it runs beside the youngest
    leaf, which rises 12-40 degrees off within millimetres of it, and the
    slice's radius would take in the leaf and grow with every iteration of
    the fit. Capped slice by slice only, it still grew by the cap's factor
    compounded (on the twins' seedlings from 2.2 to 3.7 mm, at 2/2003 from
    3.4 to 5.1 mm) and the tube swallowed the leaf's base: the leaf's node
    came out up to 1.1 cm high, or the leaf was lost to the stem. A stem
    does not thicken towards its tip.
    """
    out = np.asarray(radius, dtype=np.float64).copy()
    start = max(start, 1)
    for j in range(start, len(out)):
        out[j] = min(out[j], factor * float(np.median(out[max(0, j - window) : j])))
    out[start:] = np.minimum(out[start:], out[start - 1])
    return out


def fit_stem(points: np.ndarray, path: np.ndarray, spacing: float, noise: float, iterations: int = 3,
             stub_from: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tube model of the stem round a first path.

    ``stub_from`` is the arc length (m) from which the path is a stub carried
    on straight (:func:`straighten_apex`); the tube does not widen there.

    Returns ``(axis, radius, member)``: the refitted axis (Q, 3) sampled
    along its length, the local radius (Q,) there, and a boolean mask (N,)
    of the points within the tube (radius plus a noise margin).

    Per slice of the axis, the radius is the median distance of the points
    near the axis (within ``cap``), where a leaf's petiole joins only a few
    of them; the axis is moved to the centroid of the claimed points, slice
    by slice, and smoothed.
    """
    step = max(3.0 * spacing, 0.004)
    axis, _ = resample(path, step)
    stub = int(np.ceil(stub_from / step)) if np.isfinite(stub_from) else len(axis)
    # First radius guess: the spread of the lowest slice round the base.
    base = points[np.linalg.norm(points - axis[0], axis=1) < 0.03]
    r0 = 0.004
    if len(base) > 10:
        low = base[base[:, 2] < base[:, 2].min() + 0.02]
        if len(low) > 5:
            r0 = float(np.clip(np.median(np.linalg.norm(low[:, :2] - np.median(low[:, :2], axis=0), axis=1)), 0.001, 0.02))
    member = np.zeros(len(points), dtype=bool)
    radius = np.full(len(axis), r0)
    for _ in range(iterations):
        tree = cKDTree(axis)
        dist, near = tree.query(points, distance_upper_bound=max(4.0 * radius.max(), 0.01))
        ok = np.isfinite(dist)
        cap = 2.5 * radius[np.minimum(near, len(axis) - 1)] + noise
        inside = ok & (dist < cap)
        # Per slice: robust radius (median distance of the close points).
        r = np.full(len(axis), np.nan)
        cnt = np.bincount(near[inside], minlength=len(axis))
        order = np.argsort(near[inside], kind="stable")
        d_in, n_in = dist[inside][order], near[inside][order]
        starts = np.r_[0, np.cumsum(cnt)]
        for j in np.flatnonzero(cnt >= 4):
            r[j] = np.median(d_in[starts[j] : starts[j + 1]])
        r = running_median(r, 7)
        r = np.where(np.isfinite(r), r, np.nanmedian(r) if np.isfinite(r).any() else r0)
        radius = np.clip(r, 0.0008, 0.03)
        if stub < len(radius):
            radius = no_upward_swelling(radius, max(3, int(round(SWELL_REACH / step))), start=stub)
        member = ok & (dist < 1.35 * radius[np.minimum(near, len(axis) - 1)] + 1.5 * noise)
        # Recentre: centroid of the claimed points of each slice.
        nm = near[member]
        c = np.bincount(nm, minlength=len(axis)).astype(np.float64)
        cen = np.column_stack([np.bincount(nm, weights=points[member, a], minlength=len(axis)) for a in range(3)])
        good = c >= 4
        new = axis.copy()
        new[good] = cen[good] / c[good, None]
        axis = smooth_polyline(new, 5)
        del n_in
    axis, radius, member = _cut_tube(points, axis, radius, member, _tube_extent(points, axis, member))
    window = max(3, int(round(SWELL_REACH / step)))
    return _cut_tube(points, axis, radius, member, _leaf_at_top(points, axis, radius, member, window))


def _cut_tube(points: np.ndarray, axis: np.ndarray, radius: np.ndarray, member: np.ndarray,
              keep: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tube's first ``keep`` slices: axis, radius and members (the points nearest a slice below the last)."""
    if keep >= len(axis):
        return axis, radius, member
    axis, radius = axis[:keep], radius[:keep]
    _, near = cKDTree(axis).query(points)
    return axis, radius, member & (near < keep - 1)


def _cross_sections(points: np.ndarray, axis: np.ndarray, member: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per slice of the axis (Q,): how flat the cross-section of its claimed points is (largest over second
    eigenvalue of their spread across the axis; about 1 for a ring) and how many points it claims."""
    n = len(axis)
    tree = cKDTree(axis)
    _, near = tree.query(points[member])
    tangent = np.gradient(axis, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True) + 1e-12
    off = points[member] - axis[near]
    off -= np.einsum("ij,ij->i", off, tangent[near])[:, None] * tangent[near]
    cov = np.zeros((n, 3, 3))
    np.add.at(cov, near, off[:, :, None] * off[:, None, :])
    cnt = np.bincount(near, minlength=n)
    ev = np.linalg.eigvalsh(cov / np.maximum(cnt, 1)[:, None, None])
    return ev[:, 2] / np.maximum(ev[:, 1], 1e-12), cnt


def _tube_extent(points: np.ndarray, axis: np.ndarray, member: np.ndarray) -> int:
    """How many slices of the axis, from the base, are tube-like (points all round it).

    Near the apex the skeleton's path may run on into a young leaf; there the
    claimed points lie on a band (a flat blade) rather than a ring. A slice is
    tube-like when its points' spread across the axis is roughly round.
    """
    n = len(axis)
    if n < 6 or not member.any():
        return n
    ratio, cnt = _cross_sections(points, axis, member)
    bad = (ratio > 6.0) | (cnt < 3)
    # Going up from the middle, the first run of 3 bad slices ends the stem.
    run = np.convolve(bad.astype(int), np.ones(3, dtype=int), mode="full")[2:]
    start = n // 2
    hits = np.flatnonzero(run[start:] >= 3)
    return n if not len(hits) else start + int(hits[0])


def _leaf_at_top(points: np.ndarray, axis: np.ndarray, radius: np.ndarray, member: np.ndarray, window: int) -> int:
    """How many slices of the axis, from the base, lie below a young leaf that the tube has run on into.

    The youngest leaf may stand straight on from the stem's tip: the path runs
    on into it without a bend (:func:`straighten_apex`), and its folded blade
    is not flat enough for :func:`_tube_extent`. But from where it starts up
    to the top, every slice is wider than the stem below (over LEAF_SWELL x
    the median radius of the 2 x ``window`` slices below), and the slices are
    flat: most of them, and their median, over LEAF_FLATNESS. A stem's tip
    swells in its last slice or two, where the youngest leaves leave it; it
    takes LEAF_SLICES such slices running to the top to end the stem, within
    LEAF_REACH of the top.
    """
    n = len(axis)
    if n < 6 or not member.any():
        return n
    ratio, cnt = _cross_sections(points, axis, member)
    filled = np.flatnonzero(cnt >= 3)
    if not len(filled):
        return n
    last = int(filled[-1]) + 1
    step = float(np.median(np.linalg.norm(np.diff(axis, axis=0), axis=1)))
    lowest = last - int(LEAF_REACH / max(step, 1e-6))
    for j in range(max(n // 2, window, lowest), last - LEAF_SLICES + 1):
        base = float(np.median(radius[max(0, j - 2 * window) : j]))
        flat = ratio[j:last] > LEAF_FLATNESS
        swollen = (radius[j:last] > LEAF_SWELL * base).all()
        if swollen and flat.mean() >= 0.75 and np.median(ratio[j:last]) > LEAF_FLATNESS:
            return j
    return n
