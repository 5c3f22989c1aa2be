"""Stem, leaf and fruit segmentation of an isolated, upright plant cloud."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from phenomvs.cloud.filters import median_spacing, thin_indices, voxel_downsample_indices
from phenomvs.cloud.ground import excess_green
from phenomvs.labels import Organ
from phenomvs.segment.fruit import find_fruits, trusses
from phenomvs.segment.stem import fit_stem, stem_path
from phenomvs.skeleton.graph import knn_graph

#: A region whose least spread is over this share of its largest (eigenvalues) is a fuzzy ball.
FLOATER_ISOTROPY = 0.2
#: ... and smaller than this (m, standard deviation along its longest direction): a floater.
FLOATER_SIZE = 0.012
#: ... or, nine tenths below SOIL_HEIGHT, one thicker (m, standard deviation across its flattest direction) than
#: this many times the surface noise or one voxel: a floater joined to a few points of the stem's foot.
FLOATER_THICKNESS = 2.5
#: ... or one whose points lie farther apart (median distance to the nearest, in voxels) than this: a cloud of
#: scattered points, not a surface, which the analysis voxel samples at about one point a voxel.
FLOATER_SPARSITY = 2.0
#: A leafy region smaller than this in every direction (m) is a fragment of a leaf, not a leaf.
FRAGMENT_SIZE = 0.01
#: A leafy region nine tenths below this height (m) and not green is soil or pot joined to the stem's base
#: (the isolation's rule for low pieces, :attr:`phenomvs.cloud.isolate.IsolationOptions.rim_height`).
SOIL_HEIGHT = 0.04
#: How far past the top of the tube the youngest leaves' petioles may join the stem, m.
APEX_REACH = 0.025
#: A region of at least SPROUT_SHARE of the fewest points of a leaf that rises SPROUT_RISE m or more above the tube's
#: top is the youngest leaf, however small (on the twins 23-29 analysed points, 2-3 cm long).
SPROUT_SHARE = 0.5
SPROUT_RISE = 0.01
#: A region that small touching the stem HIDDEN_RISE m or more below every leaf's insertion, and leaving the stem
#: HIDDEN_TURN degrees or more round from the region it touches most, is the lowest leaf, which the canopy hides.
HIDDEN_TURN = 90.0
HIDDEN_RISE = 0.01
#: Patches of a leaf whose petiole the stereo lost, nearer to the stem than to any other leaf, within this of each
#: other (m): one leaf.
LOST_LEAF_GAP = 0.03
#: A detached leaf within PATCH_GAP (m) of a joined region of fewer than STUB_SHARE times the fewest points of a leaf
#: is the blade of that stub: the lowest leaf seen in two patches (0.7 cm apart on the twin that showed it; a leaf whose
#: petiole was lost lies 2.1 cm or more from any other).
PATCH_GAP = 0.015
STUB_SHARE = 3
#: Gap in azimuth (degrees) round the stem, or in height (m), that parts two petioles' contacts.
SPLIT_AZIMUTH = 60.0
SPLIT_HEIGHT = 0.008
#: Fewest contact points on each side of such a gap.
SPLIT_MIN_SEEDS = 4
#: Two regions touching by this many neighbour edges, leaving the stem within SAME_LEAF_AZIMUTH degrees
#: (their points within SAME_LEAF_REACH m of the insertion) at most SAME_LEAF_HEIGHT m apart: one leaf.
SAME_LEAF_CONTACT = 25
SAME_LEAF_AZIMUTH = 25.0
SAME_LEAF_REACH = 0.03
SAME_LEAF_HEIGHT = 0.10
#: ... or touching, leaving the stem within CLASP_AZIMUTH degrees at most CLASP_HEIGHT m apart: one petiole clasping
#: the stem, parted round it by the tube (a seedling's: 28-52 degrees apart on the twins). Two leaves that close in
#: height are consecutive, and turn 137.5 degrees (two nodes apart, 85 degrees, are 2.1 cm apart or more on the twins).
CLASP_AZIMUTH = 60.0
CLASP_HEIGHT = 0.015
#: ... or touching by at least WRAP_CONTACT neighbour edges per point of the smaller, leaving the stem within
#: WRAP_AZIMUTH degrees at most WRAP_HEIGHT m apart: a blade that comes back to the stem and touches it again
#: (on the twins 0.45-1.7 edges a point, 3-47 degrees, up to 12 cm; two leaves in contact: at most 0.37 a point).
WRAP_CONTACT = 0.4
WRAP_AZIMUTH = 50.0
WRAP_HEIGHT = 0.15
#: ... or touching, where one of them bears fruit but is no truss (:func:`phenomvs.segment.fruit.trusses`), leaving
#: the stem within FRUIT_BLADE_AZIMUTH degrees at most WRAP_HEIGHT m apart: a blade that a truss's fruit rest on,
#: parted between the leaf's insertion and the truss's peduncle, which inserts higher up (on the twins 17-31
#: degrees, 10.8-13.1 cm; leaves three nodes apart turn 52.5 degrees).
FRUIT_BLADE_AZIMUTH = 40.0
#: A piece that reaches at most PIECE_REACH m from its insertion, at most PIECE_SHARE of the size of a leafy region
#: that touches it by at least PIECE_CONTACT neighbour edges per point of the piece, inserted at most
#: SAME_LEAF_HEIGHT apart: a stretch of that leaf's petiole.
PIECE_REACH = 0.04
PIECE_SHARE = 0.25
PIECE_CONTACT = 0.25
#: ... and leaving the stem on the same side, within PIECE_TURN degrees (the youngest leaf beside the next
#: one at the apex is as small and as held by it, and turned 137.5 degrees from it).
PIECE_TURN = 90.0
#: Pieces of a region at the apex, apart once the stem's tip is taken out, that leave the stem (their points within
#: APEX_PART_BAND m of their closest approach to it) and lie at least APEX_PART_TURN degrees apart are leaves apart:
#: consecutive leaves turn 137.5 degrees; the pieces of one leaf whose petiole hugs the stem were up to 117 degrees
#: apart on the twins (stage 2, seed 62). A younger leaf is smaller than the one below it: a piece parted off is at
#: most APEX_PART_SHARE of the largest.
APEX_PART_TURN = 125.0
APEX_PART_BAND = 0.01
APEX_PART_SHARE = 0.5


@dataclass(frozen=True)
class SegmentOptions:
    """Settings of :func:`segment_plant` (lengths in metres)."""

    max_points: int = 40_000  #: points analysed; the rest take their nearest analysed point's labels
    voxel_size: float | None = None  #: analysis voxel; default 1.5x the median spacing (grown to fit max_points)
    noise: float = 0.001  #: surface noise of the cloud, widens the stem tube
    min_leaf_points: int = 30  #: smaller pieces join the leaf they touch most
    fruit_diameter: tuple[float, float] = (0.015, 0.09)  #: fruit size range
    fruit_rms: float = 0.15  #: sphere-fit RMS residual / radius below which a blob is round
    use_colour: bool = True  #: red/orange colour as a hint for fruit
    keep_peduncle: bool = True  #: label the stalks of fruit-bearing branches PEDUNCLE (5), else STEM


@dataclass
class Segmentation:
    """Per-point organ labels.

    ``label`` (N,) int32 :class:`~phenomvs.labels.Organ` codes; ``instance``
    (N,) int32: leaves 1.. bottom-up by the height of their insertion on the
    main stem, fruits 1.. bottom-up; 0 for stem and peduncle points.
    ``stem_axis`` (Q, 3) and ``stem_radius`` (Q,) describe the fitted main
    stem; ``leaf_insertions`` (L, 3) is where leaf i+1 joins it.
    """

    label: np.ndarray
    instance: np.ndarray
    stem_axis: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    stem_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    leaf_insertions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_leaves(self) -> int:
        m = self.label == Organ.LEAF
        return int(self.instance[m].max()) if m.any() else 0

    @property
    def n_fruits(self) -> int:
        m = self.label == Organ.FRUIT
        return int(self.instance[m].max()) if m.any() else 0


def segment_plant(points, colors=None, options: SegmentOptions = SegmentOptions()) -> Segmentation:
    """Label an isolated plant's points (N, 3; metres, z up, ground z = 0) as stem, leaf or fruit.

    1. Analyse a voxel-thinned subset (at most ``options.max_points``).
    2. Main stem: base-to-apex path of a level-set skeleton (heaviest branch
       at each junction), refitted as a tube of local radius; points in the
       tube are STEM.
    3. Leaves: the rest, split by where it joins the stem: each non-stem
       point goes to the insertion it is geodesically nearest (graph of the
       non-stem points); an insertion is a cluster of points touching the
       tube. Leaves are numbered by insertion height.
    4. Fruit: compact round blobs (sphere fit, diameter in ``fruit_diameter``),
       redness as a supporting hint, touching ripe fruits one by one; a branch that carries fruit on a stalk is a truss,
       its non-fruit points are PEDUNCLE (or STEM, see ``keep_peduncle``).
       A small fuzzy ball left over (an MVS floater touching the plant) is
       BACKGROUND, not a leaf.
    5. Every point takes the labels of its nearest analysed point.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    n = len(pts)
    if n == 0:
        raise ValueError("no points to segment")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    cols = None
    if colors is not None:
        cols = np.asarray(colors, dtype=np.float64)
        if cols.shape != (n, 3):
            raise ValueError(f"colors must be (N, 3) like points, got {cols.shape}")
        if cols.max(initial=0.0) > 1.0 + 1e-9:
            cols = cols / 255.0
    if n < 10:
        return Segmentation(label=np.full(n, int(Organ.STEM), np.int32), instance=np.zeros(n, np.int32))

    # 1. analysis subset
    if n > options.max_points:  # the cap decides the voxel; no need for the spacing of millions of points
        idx = thin_indices(pts, options.max_points, voxel=options.voxel_size)
        vox = options.voxel_size or median_spacing(pts[idx])  # one point a voxel: their spacing is the voxel
    else:
        vox = options.voxel_size or max(1.5 * median_spacing(pts), 1e-4)
        idx = voxel_downsample_indices(pts, vox)
    q = pts[idx]
    qc = None if cols is None else cols[idx]
    m = len(q)
    tree = cKDTree(q)

    # 2. stem
    path, stub_from = stem_path(q)
    axis, radius, stem = fit_stem(q, path, vox, options.noise, stub_from=stub_from)
    label = np.full(m, int(Organ.LEAF), dtype=np.int64)
    label[stem] = int(Organ.STEM)
    instance = np.zeros(m, dtype=np.int32)

    # 3. branches (leaves and trusses) by insertion
    graph = knn_graph(q, 8, max_edge="spacing", tree=tree)
    region, insert_h, insert_pt = _branches(q, graph, stem, axis, radius, vox, options)

    # 4. fruit
    fruit_id = find_fruits(q, qc, stem, tree, vox, options)
    is_fruit = fruit_id > 0
    truss, carries = trusses(q, region, is_fruit, tree)  # per region, at least one
    leafy = (region >= 0) & ~truss[np.maximum(region, 0)] & ~is_fruit
    floating = _floaters(q, region, np.unique(region[leafy]), vox, options)
    soil = _soil(q, qc, region, np.unique(region[leafy]))
    noise = leafy & (np.isin(region, np.r_[floating, soil]) | _soil_pieces(q, qc, leafy, graph, options.min_leaf_points))
    label[noise] = int(Organ.BACKGROUND)
    leafy &= ~noise
    region = _join_split_leaves(q, region, leafy, graph, insert_pt, axis, bears_fruit=carries & ~truss)
    region = _join_fragments(q, region, leafy)
    ped = (region >= 0) & truss[np.maximum(region, 0)] & ~is_fruit
    label[ped] = int(Organ.PEDUNCLE if options.keep_peduncle else Organ.STEM)
    label[is_fruit] = int(Organ.FRUIT)
    instance[is_fruit] = fruit_id[is_fruit]
    # number leaves by insertion height
    leaf_regions = np.unique(region[leafy])
    order = leaf_regions[np.argsort(insert_h[leaf_regions], kind="stable")]
    new_id = np.zeros(len(truss), dtype=np.int32)
    new_id[order] = np.arange(1, len(order) + 1)
    label[leafy] = int(Organ.LEAF)
    instance[leafy] = new_id[region[leafy]]

    # 5. all points
    if m == n:
        full_l, full_i = label, instance
    else:
        _, near = tree.query(pts)
        full_l, full_i = label[near], instance[near]
    return Segmentation(
        label=full_l.astype(np.int32), instance=full_i.astype(np.int32), stem_axis=axis, stem_radius=radius,
        leaf_insertions=insert_pt[order] if len(order) else np.zeros((0, 3)),
    )


def _branches(q, graph, stem, axis, radius, vox, options):
    """Region id (M,) of each non-stem point (-1 for stem), and each region's insertion height and point."""
    m = len(q)
    rest = np.flatnonzero(~stem)
    region = np.full(m, -1, dtype=np.int64)
    if not len(rest):
        return region, np.zeros(0), np.zeros((0, 3))
    # The youngest leaves unfold from the apex above the last tube-like slice: carry the axis on
    # past its top so that their petioles touch it too and make insertions of their own.
    reach_axis, reach_radius = _apex_extension(axis, radius)
    d_ax, near_ax = cKDTree(reach_axis).query(q[rest])
    touch = d_ax < reach_radius[near_ax] * 1.35 + 3.0 * max(vox, options.noise)
    sub = graph[rest][:, rest].tocsr()
    seeds = np.flatnonzero(touch)
    if not len(seeds):
        seeds = np.array([int(np.argmin(q[rest, 2]))])
    # insertion clusters: seeds joined within the seed set
    ss = sub[seeds][:, seeds]
    nc, cl = connected_components(ss, directed=False)
    # two petioles whose contacts run together round the stem are two insertions
    cl, _ = _split_insertions(q[rest][seeds] - reach_axis[near_ax[seeds]], cl)
    nc = int(cl.max()) + 1
    # one cluster = one insertion; clusters too small are noise
    dist, _, src = dijkstra(sub, directed=False, indices=seeds, min_only=True, return_predecessors=True)
    reach = np.isfinite(dist)
    seed_of = np.full(len(rest), -1)
    seed_of[seeds] = np.arange(len(seeds))
    reg = np.full(len(rest), -1, dtype=np.int64)
    reg[reach] = cl[seed_of[src[reach]]]
    # unreachable pieces: a leaf whose petiole was lost is a region of its own, the rest take the nearest
    # reached point's region
    n_joined = nc
    if (~reach).any() and reach.any():
        reg, n_detached = _detached_leaves(q[rest], q[stem], sub, reach, reg, nc)
        nc += n_detached
    elif not reach.any():
        reg[:] = 0
    # merge small regions into the region they share most edges with; but the youngest leaf, unfolding above
    # the stem's tip, may be that small (a fragment of a leaf lower down does not rise above the tip)
    top = float(axis[-1, 2])
    size = np.bincount(reg, minlength=nc)
    sprout = _youngest_leaves(reg, q[rest, 2], size, top, options.min_leaf_points)
    sprout |= (np.arange(nc) >= n_joined) & (size >= SPROUT_SHARE * options.min_leaf_points)  # detached leaves
    g = sub.tocoo()
    # ... and a low leaf that the canopy hides from most cameras may be as small, but it is a leaf of its own
    small = (size > 0) & (size < options.min_leaf_points) & ~sprout
    sprout |= _hidden_leaves(q[rest], reg, seeds, reach_axis[near_ax], _partners(q[rest], reg, g, small),
                             small & (size >= SPROUT_SHARE * options.min_leaf_points), size >= options.min_leaf_points)
    for _ in range(3):
        small = (size > 0) & (size < options.min_leaf_points) & ~sprout
        if not small.any():
            break
        best = _most_linked(reg, g, small, nc)
        move = small & (best >= 0)
        if not move.any():
            break
        mapping = np.arange(nc)
        mapping[move] = best[move]
        reg = mapping[reg]
        size = np.bincount(reg, minlength=nc)
    # pieces still small (isolated points): the region of the nearest point in a big one
    small = (size[reg] < max(options.min_leaf_points, 1)) & ~sprout[reg]
    if small.any() and (~small).any():
        _, j = cKDTree(q[rest][~small]).query(q[rest][small])
        reg[small] = reg[~small][j]
    reg = _stubs_and_patches(q[rest], reg, n_joined, STUB_SHARE * options.min_leaf_points)
    # the youngest leaves at the apex, joined only through the stem's tip above the tube, are leaves apart
    before = reg
    reg = _part_apex_leaves(q[rest], sub, reg, touch, reach_axis[near_ax], top, max(options.min_leaf_points, 1))
    # one leaf touching the tube in two nearby places: regions in contact whose insertions are close (but not
    # the leaves just parted at the apex: their insertions are as close)
    _, reg = np.unique(reg, return_inverse=True)
    nr = int(reg.max()) + 1
    was = np.zeros(nr, dtype=np.int64)
    was[reg] = before  # the region each came from
    cnt, ins = _insertions(reg, seeds, q[rest], nr)
    a, b = reg[g.row], reg[g.col]
    cross = a < b
    if cross.any():
        links = coo_matrix((np.ones(int(cross.sum())), (a[cross], b[cross])), shape=(nr, nr)).tocsr().tocoo()
        close = 2.0 * float(np.median(radius)) + 2.0 * vox
        r1, r2 = links.row, links.col
        joined = ((links.data >= 3) & (cnt[r1] > 0) & (cnt[r2] > 0)
                  & (np.linalg.norm(ins[r1] - ins[r2], axis=1) < close) & (was[r1] != was[r2]))
        merge = coo_matrix((np.ones(int(joined.sum())), (r1[joined], r2[joined])), shape=(nr, nr))
        reg = connected_components(merge, directed=False)[1][reg]
    _, reg = np.unique(reg, return_inverse=True)
    nr = int(reg.max()) + 1
    # insertion: mean of each region's seeds
    cnt, ins = _insertions(reg, seeds, q[rest], nr)
    # regions without seeds (after merging they all have some); fall back to their lowest point
    for r in np.flatnonzero(cnt == 0):
        pts_r = q[rest][reg == r]
        ins[r] = pts_r[np.argmin(pts_r[:, 2])]
    region[rest] = reg
    return region, ins[:, 2], ins


def _detached_leaves(points: np.ndarray, stem_points: np.ndarray, graph, reached: np.ndarray, region: np.ndarray,
                     n: int) -> tuple[np.ndarray, int]:
    """Regions (K,) of the non-stem ``points`` (K, 3) that no path of ``graph`` joins to the stem, and how many
    new regions, detached leaves numbered from ``n`` on, they make.

    ``reached`` (K,) are the points a path joins to the stem, with their
    ``region`` (K,; -1 for the others). Where the canopy hides the lowest
    leaf, its petiole is lost and patches of its blade float beside the
    stem, nearer to it than to any other leaf (on the twins 0.8-4.3 cm from
    the stem, 2.1-5.1 cm from the nearest leaf); a patch of a blade cut off
    by a hole lies beside the rest of its blade. So the pieces of unjoined
    points nearer to the stem (``stem_points`` (S, 3)) than to a joined
    point make leaves of their own, those within LOST_LEAF_GAP of each other
    one leaf (6/71 of the tests: two patches of its lowest leaf, over 1.5 cm
    apart), and every other unjoined piece takes the region of the nearest
    point, joined or in such a leaf.
    """
    lone = np.flatnonzero(~reached)
    _, piece = connected_components(graph[lone][:, lone], directed=False)
    to_joined, _ = cKDTree(points[reached]).query(points[lone])
    to_stem = cKDTree(stem_points).query(points[lone])[0] if len(stem_points) else np.full(len(lone), np.inf)
    nearest_joined = np.full(piece.max() + 1, np.inf)
    nearest_stem = np.full(piece.max() + 1, np.inf)
    np.minimum.at(nearest_joined, piece, to_joined)
    np.minimum.at(nearest_stem, piece, to_stem)
    own = (nearest_stem < nearest_joined)[piece]
    out = region.copy()
    n_new = 0
    if own.any():
        at = lone[own]
        pairs = cKDTree(points[at]).query_pairs(LOST_LEAF_GAP, output_type="ndarray")
        links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(at), len(at)))
        n_new, leaf = connected_components(links, directed=False)
        out[at] = n + leaf
    placed = np.flatnonzero(out >= 0)
    rest = lone[~own]
    if len(rest):
        _, j = cKDTree(points[placed]).query(points[rest])
        out[rest] = out[placed[j]]
    return out, int(n_new)


def _stubs_and_patches(points: np.ndarray, region: np.ndarray, first_detached: int, stub_points: int) -> np.ndarray:
    """Region ids (K,) with each detached leaf (ids ``first_detached`` on, :func:`_detached_leaves`) that lies
    within PATCH_GAP of a joined region of fewer than ``stub_points`` points given to that region.

    The canopy hides the lowest leaf from most cameras, and what is left of
    it can be a stub touching the stem and, beside it, a patch of its blade
    that no path joins to the stub (4/2007 of the sweep at 210,000 points: 58
    analysed points at the stem, 144 in the patch, 0.7 cm apart). Beside a
    whole leaf such a patch is a leaf of its own (or a piece that the later
    rules join). ``points`` (K, 3) are the non-stem points, ``region`` (K,)
    their regions.
    """
    out = region.copy()
    size = np.bincount(region)
    detached = np.flatnonzero((np.arange(len(size)) >= first_detached) & (size > 0))
    joined = region < first_detached
    if not len(detached) or not joined.any():
        return out
    tree, joined_region = cKDTree(points[joined]), region[joined]
    for d in detached:
        patch = region == d
        dist, j = tree.query(points[patch], distance_upper_bound=PATCH_GAP)
        near = np.isfinite(dist)
        if near.any():
            stub = joined_region[j[near][np.argmin(dist[near])]]
            if size[stub] < stub_points:
                out[patch] = stub
    return out


def _join_split_leaves(q: np.ndarray, region: np.ndarray, leafy: np.ndarray, graph, insertion: np.ndarray,
                       axis: np.ndarray, bears_fruit: np.ndarray | None = None) -> np.ndarray:
    """Region ids (M,) with the pieces of one leaf, parted by the stem's tube, joined.

    Where a petiole runs close along the stem, the tube claims a stretch of it
    and the leaf reaches the stem twice or more, up to 10 cm apart, as regions that
    still touch each other. Two leaves in contact near the stem are young
    ones at the apex, and they leave it at different azimuths: the spiral
    turns 137.5 degrees a node, so only leaves five or eight nodes apart come
    within about 30 degrees, and those are seldom within 10 cm of height and
    in contact (on the twins' sweep, none were). So leafy regions
    joined by at least SAME_LEAF_CONTACT edges of ``graph`` (the analysed
    points' neighbour graph), whose insertions (``insertion`` (R, 3), per
    region) lie within SAME_LEAF_HEIGHT of each other and which leave the
    stem (``axis`` (Q, 3)) within SAME_LEAF_AZIMUTH degrees, are one leaf;
    it takes the id of its lowest piece, where the petiole starts. Trusses
    are not leafy and are never joined.

    The tube can also cut off a short stretch of petiole below it: a piece
    hugging the stem, whose azimuth there means little (on the twins it left
    the stem 3-62 degrees from the rest of its leaf). Such a piece reaches at
    most PIECE_REACH from its insertion, is at most PIECE_SHARE of the region
    it touches and is held by it along its length (PIECE_CONTACT edges a
    point); it joins that region if it leaves the stem within PIECE_TURN
    degrees of it (the youngest leaf beside the next one is as small and as
    held, but on the far side). A small whole leaf lying against another
    reaches farther (the lowest leaves: 10 cm and more).

    A seedling's petiole clasps its short stem, and the tube parts it round
    the stem into two pieces that insert at one height and touch; their
    azimuths, taken next to the stem, differ by up to 52 degrees on the
    twins, and where the tube took most of the petiole they touch along a
    line only (0.24 edges a point of the smaller at 1/1006). Touching pieces
    within CLASP_AZIMUTH degrees and CLASP_HEIGHT of height are one leaf: two
    leaves that close in height are consecutive and turn 137.5 degrees.

    A blade can also come back to the stem and touch it again, up to 12 cm
    from its insertion and 47 degrees round from it: two regions again, one
    held by the other along a cut across the blade (WRAP_CONTACT or more
    edges a point of the smaller: 0.45 where the smaller is the petiole's
    piece, 6/41 of the sweep, 0.67-1.7 where it is the blade's; two leaves
    lying against each other touched by 0.37 a point at most on the twins).
    Within WRAP_AZIMUTH degrees and WRAP_HEIGHT of height they are one leaf.

    Where the tube claims a petiole both below and above a stretch of it,
    that stretch is a region touching no other leafy point: small (PIECE_REACH,
    PIECE_SHARE) and leaving the stem within SAME_LEAF_AZIMUTH degrees of a
    leaf inserted within CLASP_HEIGHT of it (the youngest leaf of a seedling,
    1/1007 of the bench's cohort: 7 degrees and 6 mm apart), it is a piece of
    that leaf; two leaves that close in height turn 52 degrees or more.

    The fruit of a truss resting on a blade join it to the truss's peduncle,
    and the split by insertion can give much of the blade to the peduncle's
    insertion, some centimetres above the leaf's: a leafy region bearing fruit
    (``bears_fruit`` (R,), per region; not a truss) holds the rest of a leaf
    it touches by SAME_LEAF_CONTACT edges, leaving the stem within
    FRUIT_BLADE_AZIMUTH degrees of it, up to WRAP_HEIGHT apart.
    """
    if len(np.unique(region[leafy])) < 2:
        return region
    g = graph.tocoo()
    a, b = region[g.row], region[g.col]
    cross = leafy[g.row] & leafy[g.col] & (a != b)
    n = len(insertion)
    lo, hi = np.minimum(a[cross], b[cross]), np.maximum(a[cross], b[cross])
    links = coo_matrix((np.ones(len(lo)), (lo, hi)), shape=(n, n)).tocsr().tocoo()
    # the pairs in contact, and those inserted within CLASP_HEIGHT of each other, in contact or not
    ids = np.unique(region[leafy])
    i, j = np.triu_indices(len(ids), 1)
    close = np.abs(insertion[ids[i], 2] - insertion[ids[j], 2]) <= CLASP_HEIGHT
    r1, r2 = np.unique(np.r_[np.c_[links.row, links.col], np.c_[ids[i][close], ids[j][close]]], axis=0).T
    contact = links.toarray()[r1, r2] / 2  # each undirected edge is stored both ways
    # A short stretch of petiole cut off by the tube hugs the stem, where its own azimuth means little; it is
    # known by being short, small beside the region it touches, and held by it along much of its length.
    size = np.bincount(region[leafy], minlength=n)
    reach = np.zeros(n)
    leafy_at = np.flatnonzero(leafy)
    np.maximum.at(reach, region[leafy_at], np.linalg.norm(q[leafy_at] - insertion[region[leafy_at]], axis=1))
    stub = np.where(size[r1] <= size[r2], r1, r2)
    whole = np.where(stub == r1, r2, r1)
    piece = (reach[stub] <= PIECE_REACH) & (size[stub] <= PIECE_SHARE * size[whole])
    held = piece & (contact >= PIECE_CONTACT * size[stub])
    touching = contact >= SAME_LEAF_CONTACT
    # a blade that touches the stem again, held by the rest of it along a cut across the blade
    wrapped = touching & (contact >= WRAP_CONTACT * size[stub])
    # a stretch of petiole cut off by the tube above and below, touching no other leafy point
    cut = piece & (contact == 0)
    cand = touching | held | cut
    if not cand.any():
        return region
    r1, r2 = r1[cand], r2[cand]
    touching, held, wrapped, cut = (rule[cand] for rule in (touching, held, wrapped, cut))
    laden = np.zeros(n, dtype=bool) if bears_fruit is None else np.asarray(bears_fruit)[:n]
    on_blade = touching & (laden[r1] | laden[r2])
    _, foot = cKDTree(axis).query(insertion)
    azimuth = np.full(n, np.nan)
    for r in np.unique(np.r_[r1, r2]):
        azimuth[r] = _leaving_azimuth(q, axis[foot[r]], leafy & (region == r), insertion[r])
    turn = _turn(azimuth[r1], azimuth[r2])
    rise = np.abs(insertion[r1, 2] - insertion[r2, 2])
    same = ((touching & (turn <= SAME_LEAF_AZIMUTH) | held & (turn < PIECE_TURN)) & (rise <= SAME_LEAF_HEIGHT)
            | touching & (turn <= CLASP_AZIMUTH) & (rise <= CLASP_HEIGHT)
            | wrapped & (turn <= WRAP_AZIMUTH) & (rise <= WRAP_HEIGHT)
            | cut & (turn <= SAME_LEAF_AZIMUTH) & (rise <= CLASP_HEIGHT)
            | on_blade & (turn <= FRUIT_BLADE_AZIMUTH) & (rise <= WRAP_HEIGHT))
    if not same.any():
        return region
    merge = coo_matrix((np.ones(int(same.sum())), (r1[same], r2[same])), shape=(n, n))
    _, piece = connected_components(merge, directed=False)
    joined = np.unique(np.r_[r1[same], r2[same]])
    lowest: dict[int, int] = {}
    for r in joined[np.argsort(insertion[joined, 2], kind="stable")]:
        lowest.setdefault(int(piece[r]), int(r))
    to = np.arange(n)
    to[joined] = [lowest[int(piece[r])] for r in joined]
    return np.where(leafy, to[np.maximum(region, 0)], region)


def _split_insertions(offsets: np.ndarray, cluster: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split contact clusters that are two petioles: new cluster ids (S,) and each new cluster's origin.

    The origin of a new cluster is its original cluster id ``c``, or ``-1 - c``
    where it is one side of a split ``c``.

    ``offsets`` (S, 3) are the seeds' offsets from their nearest axis point,
    m; ``cluster`` (S,) their contact cluster. One petiole touches the stem on
    one side, within an unbroken arc of azimuths and an unbroken run of
    heights; two leaves whose contacts run together at the apex (or at close
    nodes) show a gap of at least SPLIT_AZIMUTH degrees between two arcs of
    azimuth, or SPLIT_HEIGHT metres between two runs of height. Each side of
    the gap must hold SPLIT_MIN_SEEDS seeds.
    """
    out = np.empty(len(cluster), dtype=np.int64)
    parent: list[int] = []
    azimuth = np.degrees(np.arctan2(offsets[:, 1], offsets[:, 0])) % 360.0
    height = offsets[:, 2]
    for c in np.unique(cluster):
        mem = np.flatnonzero(cluster == c)
        part = _two_runs(azimuth[mem], height[mem])
        for side in np.unique(part):
            out[mem[part == side]] = len(parent)
            parent.append(int(c) if len(np.unique(part)) == 1 else -1 - int(c))
    return out, np.asarray(parent, dtype=np.int64)


def _two_runs(azimuth: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Side (K,) 0/1 of each seed: 1 for the seeds beyond a gap in azimuth (degrees) or height (m), else all 0."""
    k = len(azimuth)
    side = np.zeros(k, dtype=np.int64)
    if k < 2 * SPLIT_MIN_SEEDS:
        return side
    order = np.argsort(azimuth)
    a = azimuth[order]
    gaps = np.diff(np.r_[a, a[0] + 360.0])  # gap after each sorted seed, the last one wrapping round
    two = np.argsort(gaps)[-2:]
    if gaps[two].min() >= SPLIT_AZIMUTH:
        lo, hi = np.sort(two)
        inner = order[lo + 1 : hi + 1]
        if SPLIT_MIN_SEEDS <= len(inner) <= k - SPLIT_MIN_SEEDS:
            side[inner] = 1
            return side
    order = np.argsort(height)
    gaps = np.diff(height[order])
    j = int(np.argmax(gaps))
    if gaps[j] >= SPLIT_HEIGHT and SPLIT_MIN_SEEDS <= j + 1 <= k - SPLIT_MIN_SEEDS:
        side[order[j + 1 :]] = 1
    return side


def _apex_extension(axis: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The stem axis (Q + E, 3) carried on APEX_REACH metres past its top along its last tangent, and its radius.

    The extension keeps the top slice's radius; its step is the axis' own.
    """
    if len(axis) < 3:
        return axis, radius
    step = float(np.median(np.linalg.norm(np.diff(axis, axis=0), axis=1)))
    back = axis[-1] - axis[max(0, len(axis) - 1 - max(2, int(round(0.01 / max(step, 1e-6)))))]
    norm = float(np.linalg.norm(back))
    if step <= 0 or norm <= 0:
        return axis, radius
    k = int(np.ceil(APEX_REACH / step))
    ext = axis[-1] + np.outer(np.arange(1, k + 1) * step, back / norm)
    return np.vstack([axis, ext]), np.r_[radius, np.full(k, radius[-1])]


def _part_apex_leaves(points: np.ndarray, graph, region: np.ndarray, core: np.ndarray, foot: np.ndarray, top: float,
                      min_points: int) -> np.ndarray:
    """Region ids (K,) with a region at the apex parted into the leaves that meet only through the stem's tip.

    Above the tube's end the stem's tip is a ring of points round the axis's
    extension, all touching it: the contacts of the two or three youngest
    leaves and of that ring run together into one cluster with no gap of
    azimuth to split it, and the leaves became one. Without the points that
    touch the axis (``core`` (K,)), such a region falls apart into its leaves;
    pieces of at least ``min_points`` (or of SPROUT_SHARE of them, rising
    SPROUT_RISE above the tube's top: the youngest leaf, as in
    :func:`_branches`) leaving the stem APEX_PART_TURN degrees
    or more apart are leaves of their own (consecutive leaves turn 137.5
    degrees), the rest of the region goes to the nearest of them.
    ``points`` (K, 3) are the non-stem points, ``graph`` their neighbour graph,
    ``foot`` (K, 3) each point's nearest axis point, ``top`` the height (m) of
    the tube's top; only regions touching the axis above it are looked at.
    """
    out = region.copy()
    next_id = int(region.max()) + 1
    for r in np.unique(region[core & (points[:, 2] >= top)]):
        mine = region == r
        keep = np.flatnonzero(mine & ~core)
        if len(keep) < 2 * min_points:
            continue
        _, comp = connected_components(graph[keep][:, keep], directed=False)
        sizes = np.bincount(comp)
        big = np.flatnonzero((sizes >= min_points) | _youngest_leaves(comp, points[keep, 2], sizes, top, min_points))
        if len(big) < 2:
            continue
        # where each piece leaves the stem: its points within APEX_PART_BAND of its closest approach to the axis
        out_dir = points[keep] - foot[keep]
        gap = np.linalg.norm(out_dir, axis=1)
        closest = np.full(len(sizes), np.inf)
        np.minimum.at(closest, comp, gap)
        base = gap <= closest[comp] + APEX_PART_BAND
        leaves = np.degrees(np.arctan2(np.bincount(comp[base], weights=out_dir[base, 1], minlength=len(sizes)),
                                       np.bincount(comp[base], weights=out_dir[base, 0], minlength=len(sizes))))
        # ... and where the whole piece lies: a seedling's youngest leaf clasps the tip, its pieces leave the stem
        # on two sides and lie on one
        lies = np.degrees(np.arctan2(np.bincount(comp, weights=out_dir[:, 1]), np.bincount(comp, weights=out_dir[:, 0])))

        parts: list[list[int]] = []
        largest = int(sizes[big].max())
        for c in big[np.argsort(-sizes[big])]:
            turns = [min(_turn(leaves[c], leaves[part[0]]), _turn(lies[c], lies[part[0]])) for part in parts]
            if not parts or (min(turns) >= APEX_PART_TURN and sizes[c] <= APEX_PART_SHARE * largest):
                parts.append([int(c)])
            else:
                parts[int(np.argmin(turns))].append(int(c))
        if len(parts) < 2:
            continue
        part_of = np.full(len(sizes), -1)
        for j, part in enumerate(parts):
            part_of[part] = j
        placed = np.flatnonzero(part_of[comp] >= 0)  # indices into keep
        rest_of = np.flatnonzero(mine)
        _, nearest = cKDTree(points[keep[placed]]).query(points[rest_of])
        side = part_of[comp[placed[nearest]]]
        ids = np.r_[r, np.arange(next_id, next_id + len(parts) - 1)]
        out[rest_of] = ids[side]
        next_id += len(parts) - 1
    return out


def _youngest_leaves(group: np.ndarray, height: np.ndarray, size: np.ndarray, top: float, min_points: int) -> np.ndarray:
    """Whether each group (G,) of points is the youngest leaf, however small: it holds at least SPROUT_SHARE of
    ``min_points`` (``size`` (G,) points) and rises SPROUT_RISE m or more above the tube's ``top``.

    ``group`` (K,) is each point's group, ``height`` (K,) its z, m. A fragment
    of a leaf lower down does not rise above the stem's tip.
    """
    high = np.full(len(size), -np.inf)
    np.maximum.at(high, group, height)
    return (size >= SPROUT_SHARE * min_points) & (high >= top + SPROUT_RISE)


def _most_linked(group: np.ndarray, graph, which: np.ndarray, n: int) -> np.ndarray:
    """For each of the ``n`` groups flagged in ``which`` (n,), the other group it shares most edges of ``graph``
    (COO, over the points whose group is ``group``) with; -1 for the others and where none."""
    a, b = group[graph.row], group[graph.col]
    cross = (a != b) & which[a]
    best = np.full(n, -1)
    if not cross.any():
        return best
    links = coo_matrix((np.ones(int(cross.sum())), (a[cross], b[cross])), shape=(n, n)).tocsr().tocoo()
    o = np.lexsort((-links.data, links.row))
    first = o[np.r_[True, links.row[o[1:]] != links.row[o[:-1]]]]
    best[links.row[first]] = links.col[first]
    return best


def _partners(points: np.ndarray, group: np.ndarray, graph, small: np.ndarray) -> np.ndarray:
    """The group (G,) each ``small`` (G,) one would join: the one it shares most edges of ``graph`` with, or for
    a piece touching none, the group of the nearest point not in a small one; -1 for the others."""
    partner = _most_linked(group, graph, small, len(small))
    alone = np.flatnonzero(small & (partner < 0))
    big = ~small[group]
    if len(alone) and big.any():
        tree, big_group = cKDTree(points[big]), group[big]
        for c in alone:
            _, j = tree.query(points[group == c])
            partner[c] = np.bincount(big_group[j]).argmax()
    return partner


def _hidden_leaves(points: np.ndarray, group: np.ndarray, seeds: np.ndarray, foot: np.ndarray, partner: np.ndarray,
                   candidates: np.ndarray, leaves: np.ndarray) -> np.ndarray:
    """Whether each group (G,) among ``candidates`` (G,) is the lowest leaf, seen only in part, and not a piece of
    its ``partner`` (G,; the group it touches most, -1 for none).

    The canopy hides the lowest leaf of a grown plant from most cameras: on
    the twins 18-26 of its analysed points are left, fewer than a leaf's
    fewest, and it was merged into the leaf above. It still touches the stem
    (``seeds``: indices of the points that do; a group's insertion is their
    median, :func:`_insertions`) HIDDEN_RISE or more below the insertions of
    all the ``leaves`` (G,; the groups big enough to be leaves) and leaves it
    HIDDEN_TURN degrees or more round from its partner (137-151 degrees on
    the twins). A piece of a leaf cut off at the stem leaves on that leaf's
    side (40-48 degrees at the apex), and the pieces of a seedling's youngest
    leaf, which the tube swallows, lie above the leaves below it. Below
    SOIL_HEIGHT a piece that small is as likely a clod or an MVS floater at
    the stem's foot (seedling 1/22 of the sweep), and no leaf of the twins
    inserts that low. ``points`` (K, 3) and ``foot`` (K, 3), each point's
    nearest axis point, m.
    """
    out = np.zeros(len(candidates), dtype=bool)
    touching, insertion = _insertions(group, seeds, points, len(candidates))
    inserted = leaves & (touching > 0)
    if not inserted.any():
        return out
    floor = insertion[inserted, 2].min() - HIDDEN_RISE
    for c in np.flatnonzero(candidates & (partner >= 0) & (touching > 0)):
        p = partner[c]
        if not touching[p] or not SOIL_HEIGHT <= insertion[c, 2] <= floor:
            continue
        turn = _turn(_leaving_azimuth(points, foot, group == c, insertion[c]),
                     _leaving_azimuth(points, foot, group == p, insertion[p]))
        out[c] = turn >= HIDDEN_TURN
    return out


def _leaving_azimuth(points: np.ndarray, foot: np.ndarray, members: np.ndarray, insertion: np.ndarray) -> float:
    """Azimuth (degrees) in which the ``members`` (K,) of a region leave the stem: the mean offset from the axis
    of those within SAME_LEAF_REACH of its ``insertion`` (3,), m (of all of them where none are). ``foot`` is
    each point's nearest axis point (K, 3), or one axis point (3,) for them all."""
    at = np.flatnonzero(members)
    near = at[np.linalg.norm(points[at] - insertion, axis=1) < SAME_LEAF_REACH]
    at = near if len(near) else at
    out = points[at].mean(axis=0) - (foot if foot.ndim == 1 else foot[at].mean(axis=0))
    return float(np.degrees(np.arctan2(out[1], out[0])))


def _turn(a, b):
    """Unsigned difference of azimuths ``a`` and ``b`` (degrees, arrays or scalars), in [0, 180]."""
    return np.abs((np.asarray(a) - b + 180.0) % 360.0 - 180.0)


def _insertions(region: np.ndarray, seeds: np.ndarray, points: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Seed count (n,) of each region and the median (n, 3) of its seeds: where it joins the stem.

    The median, not the mean: a few stray seeds (noise hugging the stem far
    below the petiole) would pull a mean centimetres off the insertion.
    """
    seed_region = region[seeds]
    count = np.bincount(seed_region, minlength=n).astype(np.float64)
    out = np.zeros((n, 3))
    order = np.argsort(seed_region, kind="stable")
    starts = np.r_[0, np.cumsum(count.astype(np.int64))]
    for r in np.flatnonzero(count > 0):
        out[r] = np.median(points[seeds[order[starts[r] : starts[r + 1]]]], axis=0)
    return count, out


def _join_fragments(q: np.ndarray, region: np.ndarray, leafy: np.ndarray) -> np.ndarray:
    """Region ids (M,) with leaf fragments joined to the leaf nearest them.

    A piece cut off a blade by a hole in the reconstruction can still touch
    the stem and so make a region of its own; but even the youngest leaf,
    with its petiole, is longer than FRAGMENT_SIZE, while such a piece is a
    few millimetres across. Each leafy region whose largest extent is under
    FRAGMENT_SIZE takes the region of the nearest point of a larger leaf.
    """
    ids = np.unique(region[leafy])
    if len(ids) < 2:
        return region
    small = [r for r in ids if np.ptp(q[leafy & (region == r)], axis=0).max() < FRAGMENT_SIZE]
    if not small or len(small) == len(ids):
        return region
    big = leafy & ~np.isin(region, small)
    tree = cKDTree(q[big])
    big_region = region[big]
    out = region.copy()
    for r in small:
        mem = leafy & (region == r)
        _, j = tree.query(q[mem])
        out[mem] = np.bincount(big_region[j]).argmax()
    return out


def _floaters(q: np.ndarray, region: np.ndarray, candidates: np.ndarray, vox: float, options: SegmentOptions) -> np.ndarray:
    """Regions (ids among ``candidates``) that are floating reconstruction noise, not organs.

    An MVS floater is a small fuzzy ball: its points spread about as much in
    every direction. A leaf, however young, is a sheet with a stalk: its
    least spread (surface noise) is a small fraction of its largest. At the
    stem's foot a floater joined to a few of the stem's own points, which the
    tube left out, is drawn out along the stem and no ball, but it is thick
    (on the twins' seedlings 3.0-3.7 mm across its flattest direction, where a
    leaf's or petiole's piece is its noise and the voxel thick): taken for a
    leaf, it put a node at 1.3 cm, under the lowest leaf's at 4-5 cm. And a
    floater standing apart from the plant, drawn out too, is counted a
    detached leaf whatever its shape; but it is sparse: its points scatter
    through a volume, where the analysis subset holds about one point a voxel
    of a leaf's or stem's surface (on the twins the median distance from a
    point to its nearest is 0.8-1.3 voxels on any organ's piece, 3.2 on the
    two detached floaters of 21 and 25 points that made a seedling's fourth
    node, at 0.4-0.6 cm).
    """
    out = []
    for r in candidates:
        pts = q[region == r]
        if len(pts) > 8 * options.min_leaf_points or len(pts) < 4:
            continue
        ev = np.linalg.eigvalsh(np.cov(pts.T))
        ball = ev[0] > FLOATER_ISOTROPY * ev[2] and np.sqrt(ev[2]) < FLOATER_SIZE
        low = np.percentile(pts[:, 2], 90) < SOIL_HEIGHT
        sparse = np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]) > FLOATER_SPARSITY * vox
        if ball or sparse or (low and np.sqrt(ev[0]) > FLOATER_THICKNESS * max(options.noise, vox)):
            out.append(int(r))
    return np.asarray(out, dtype=np.int64)


def _soil(q: np.ndarray, qc: np.ndarray | None, region: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Regions (ids among ``candidates``) that are soil or pot, not leaves: nine tenths of their points
    below SOIL_HEIGHT and their median excess green below 0. The isolation drops such low, grey or brown
    pieces when they stand apart; joined to the stem's base they reach the segmentation as one more leaf
    round its foot. A leaf that low is a seedling's, and green. Without colours nothing is soil."""
    if qc is None:
        return np.zeros(0, dtype=np.int64)
    out = []
    for r in candidates:
        members = region == r
        if np.percentile(q[members, 2], 90) < SOIL_HEIGHT and np.median(excess_green(qc[members])) < 0.0:
            out.append(int(r))
    return np.asarray(out, dtype=np.int64)


def _soil_pieces(q: np.ndarray, qc: np.ndarray | None, leafy: np.ndarray, graph, min_points: int) -> np.ndarray:
    """Mask (M,) of the ``leafy`` points that are pieces of soil or pot inside a leaf's region: joined pieces of
    at least ``min_points`` points below SOIL_HEIGHT whose excess green is below 0.

    A low leaf resting on the pot's rim or on a soil crust brings it into the
    isolated plant, and the split by insertion gives it to that leaf (on the
    twins a grey rim 13 cm out from the stem went to the two lowest leaves
    and made them 46 cm long). A leaf is green however low it hangs;
    without colours nothing is soil. :func:`_soil` takes whole regions that
    are soil; this, the soil within a leaf's region.
    """
    out = np.zeros(len(q), dtype=bool)
    if qc is None:
        return out
    low = np.flatnonzero(leafy & (q[:, 2] < SOIL_HEIGHT) & (excess_green(qc) < 0.0))
    if len(low) < min_points:
        return out
    _, piece = connected_components(graph[low][:, low], directed=False)
    out[low] = (np.bincount(piece) >= min_points)[piece]
    return out
