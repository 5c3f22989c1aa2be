"""Organ segmentation on digital twins: class IoU, leaf instances bottom-up, fruit, input checks."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phenomvs.evaluate import segmentation_scores
from phenomvs.labels import Organ
from phenomvs.segment import SegmentOptions, segment_plant
from phenomvs.synth import make_twin


def _plant(stage: int, seed: int, n: int):
    c = make_twin(stage, seed, n).cloud_in_model_frame()
    keep = c.fields["label"] > 0
    return c.points[keep], c.colors[keep], c.fields["label"][keep], c.fields["instance"][keep]


@pytest.fixture(scope="module")
def stage4():
    p, col, lab, ins = _plant(4, 0, 100_000)
    return p, col, lab, ins, segment_plant(p, col)


@pytest.fixture(scope="module")
def stage7():
    p, col, lab, ins = _plant(7, 0, 120_000)
    return p, col, lab, ins, segment_plant(p, col)


def test_stage4_iou_and_leaf_count(stage4):
    p, _, lab, ins, seg = stage4
    s = segmentation_scores(lab, seg.label)
    # measured 0.950 / 0.998 at 150k points
    assert s.per_class[Organ.STEM].iou >= 0.90
    assert s.per_class[Organ.LEAF].iou >= 0.97
    assert seg.n_leaves == len(np.unique(ins[lab == Organ.LEAF]))


def test_stage3_iou():
    p, col, lab, _ = _plant(3, 1, 60_000)
    seg = segment_plant(p, col)
    s = segmentation_scores(lab, seg.label)
    assert s.per_class[Organ.STEM].iou >= 0.88
    assert s.per_class[Organ.LEAF].iou >= 0.97


def test_stage1_seedling_level():
    # The stem bar (0.85) is NOT reached on seedlings: the apex's young leaves are claimed as stem.
    p, col, lab, _ = _plant(1, 0, 60_000)
    seg = segment_plant(p, col)
    s = segmentation_scores(lab, seg.label)
    assert s.per_class[Organ.STEM].iou >= 0.70
    assert s.per_class[Organ.LEAF].iou >= 0.80


def test_instances_bottom_up(stage4):
    p, _, lab, ins, seg = stage4
    z = seg.leaf_insertions[:, 2]
    assert len(z) == seg.n_leaves and np.all(np.diff(z) >= 0)
    leaf = seg.label == Organ.LEAF
    assert set(np.unique(seg.instance[leaf])) == set(range(1, seg.n_leaves + 1))
    assert np.all(seg.instance[seg.label == Organ.STEM] == 0)
    # most predicted leaves are mostly one true leaf, and those keep the true bottom-up order
    # (known weakness: two touching leaves can be merged while another is split)
    major, purity = [], []
    for k in range(1, seg.n_leaves + 1):
        t = ins[(seg.instance == k) & leaf & (lab == Organ.LEAF)]
        major.append(np.bincount(t).argmax())
        purity.append(np.mean(t == major[-1]))
    purity = np.array(purity)
    assert np.median(purity) > 0.95
    assert np.mean(purity > 0.9) >= 0.75
    pure = [m for m, u in zip(major, purity) if u > 0.9]
    assert pure == sorted(pure)


def test_stage7_fruit_and_iou(stage7):
    p, _, lab, ins, seg = stage7
    s = segmentation_scores(lab, seg.label)
    assert s.per_class[Organ.STEM].iou >= 0.90
    assert s.per_class[Organ.LEAF].iou >= 0.97
    assert s.per_class[Organ.FRUIT].iou >= 0.6
    assert seg.n_fruits >= 6
    fz = [p[(seg.label == Organ.FRUIT) & (seg.instance == k), 2].mean() for k in range(1, seg.n_fruits + 1)]
    assert np.all(np.diff(fz) >= -0.05)  # numbered bottom-up by centre height


def test_shapes_and_errors(stage4):
    p, col, _, _, seg = stage4
    assert seg.label.shape == seg.instance.shape == (len(p),)
    assert seg.label.dtype == np.int32
    with pytest.raises(ValueError):
        segment_plant(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        segment_plant(np.zeros((10, 2)))
    with pytest.raises(ValueError):
        segment_plant(p[:100], col[:50])
    seg2 = segment_plant(p[::4], None, SegmentOptions(max_points=8000))
    assert seg2.label.shape == (len(p[::4]),)


def _polyline(*legs):
    """Points every 2 mm along straight legs, each (length m, angle from the vertical in degrees, in x-z)."""
    points = [np.zeros(3)]
    for length, degrees in legs:
        step = 0.002 * np.array([np.sin(np.radians(degrees)), 0.0, np.cos(np.radians(degrees))])
        for _ in range(int(round(length / 0.002))):
            points.append(points[-1] + step)
    return np.array(points)


def test_a_path_bent_into_the_youngest_leaf_goes_on_straight():
    from phenomvs.segment.stem import APEX_STUB, straighten_apex

    bent = _polyline((0.20, 0.0), (0.04, 30.0))  # 20 cm of stem, then 4 cm into a leaf 30 degrees off
    path, stub_from = straighten_apex(bent)
    assert stub_from == pytest.approx(0.20, abs=0.006)
    top = path[path[:, 2] > 0.21]
    assert len(top) and np.abs(top[:, 0]).max() < 0.003  # carried on along the stem, not into the leaf
    assert path[-1, 2] == pytest.approx(stub_from + APEX_STUB, abs=0.006)
    # The stem below the bend keeps the path's own vertices.
    below = bent[bent[:, 2] < stub_from - 0.002]
    np.testing.assert_array_equal(path[: len(below)], below)


def test_the_stub_past_a_bend_does_not_swell_into_the_youngest_leaf():
    from phenomvs.segment.stem import fit_stem

    # A seedling's stem, 2 mm in radius and 7 cm tall, its points all round it; from 6.5 cm up its youngest leaf,
    # 4 mm wide, rises beside it 20 degrees off towards +x for 3 cm. The path runs up the stem to 6 cm, and from
    # there straighten_apex has carried it on straight 2.5 cm.
    rng = np.random.default_rng(3)
    turn = rng.uniform(0.0, 2 * np.pi, 4000)
    stem = np.column_stack([0.002 * np.cos(turn), 0.002 * np.sin(turn), rng.uniform(0.0, 0.07, 4000)])
    along, lean = rng.uniform(0.0, 0.03, 1500), np.radians(20.0)
    leaf = np.column_stack([0.002 + along * np.sin(lean), rng.uniform(-0.002, 0.002, 1500), 0.065 + along * np.cos(lean)])
    points = np.vstack([stem, leaf]) + rng.normal(0.0, 0.0003, (5500, 3))
    path = np.column_stack([np.zeros(43), np.zeros(43), np.linspace(0.0, 0.085, 43)])
    axis, radius, member = fit_stem(points, path, spacing=0.0008, noise=0.0003, stub_from=0.06)
    # Capped only slice by slice, the stub swelled to 1.4 x the stem's radius and claimed 10 % of the leaf above
    # the stem's tip.
    below = np.median(radius[(axis[:, 2] > 0.02) & (axis[:, 2] < 0.055)])
    assert radius[axis[:, 2] > 0.06].max() < 1.15 * below
    assert not member[4000:][points[4000:, 2] > 0.075].any()


def test_a_straight_or_gently_curved_path_is_left_as_it_is():
    from phenomvs.segment.stem import straighten_apex

    for path in (_polyline((0.3, 0.0)), _polyline(*[(0.01, a) for a in np.linspace(0.0, 6.0, 30)])):
        out, stub_from = straighten_apex(path)
        assert not np.isfinite(stub_from)
        assert out is path


def test_the_stem_walk_starts_at_the_stem_foot_not_on_a_pot_rim():
    from phenomvs.segment.stem import walk_from_stem_foot
    from phenomvs.skeleton import Skeleton

    # A skeleton of a pot's rim (a ring 13 cm out, 1.4 cm up, its lowest node 5 mm up), a leaf drooping from the
    # stem at 7 cm onto the far side of the rim, and the stem from its foot 6 mm up to 50 cm.
    angles = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    rim = np.column_stack([0.13 * np.cos(angles), 0.13 * np.sin(angles), 0.014 - 0.009 * (angles == 0)])
    leaf = np.linspace([-0.13, 0.0, 0.02], [0.0, 0.0, 0.07], 20, endpoint=False)
    stem = np.column_stack([np.zeros(50), np.zeros(50), np.linspace(0.006, 0.5, 50)])
    n_rim, n_leaf = len(rim), len(leaf)
    ring = [(i, (i + 1) % n_rim) for i in range(n_rim)]
    drooping = [(n_rim // 2, n_rim)] + [(n_rim + i, n_rim + i + 1) for i in range(n_leaf - 1)]
    at_7cm = n_rim + n_leaf + int(np.argmin(np.abs(stem[:, 2] - 0.07)))
    up = [(n_rim + n_leaf + i, n_rim + n_leaf + i + 1) for i in range(len(stem) - 1)]
    sk = Skeleton(nodes=np.vstack([rim, leaf, stem]), edges=np.array(ring + drooping + [(n_rim + n_leaf - 1, at_7cm)] + up))
    walk = walk_from_stem_foot(sk, root=0)  # the skeleton grew from the rim's lowest node
    np.testing.assert_allclose(sk.nodes[walk[0]], stem[0])
    np.testing.assert_allclose(sk.nodes[walk[-1]], stem[-1])
    assert not np.isin(walk, np.arange(n_rim + n_leaf)).any()
    # A walk that rises from its root at once is left as it is.
    np.testing.assert_array_equal(walk_from_stem_foot(sk, root=n_rim + n_leaf), walk)


def _leaf_stub(azimuth_deg: float, height: float, n: int, rng) -> np.ndarray:
    """``n`` points of a petiole leaving a vertical stem (radius 4 mm, axis x = y = 0) at ``height`` (m), 2 cm out
    at ``azimuth_deg``; the first two touch the stem."""
    out = np.r_[0.004, 0.005, rng.uniform(0.006, 0.02, n - 2)]
    a = np.radians(azimuth_deg + rng.normal(0.0, 3.0, n))
    return np.column_stack([out * np.cos(a), out * np.sin(a), height + 0.2 * (out - 0.004)])


@pytest.mark.parametrize("azimuth, height, hidden", [
    (140.0, 0.060, True),   # the lowest leaf, turned a node's 137.5 degrees from the next, 2 cm below it
    (40.0, 0.060, False),   # a piece of the next leaf, its blade drooping to the stem on its side
    (140.0, 0.077, False),  # on the far side but at the same height: a piece of a petiole clasping the stem
    (140.0, 0.110, False),  # above the leaves: a piece of a seedling's youngest leaf, which the tube swallows
    (140.0, 0.030, False),  # at the foot, where a piece that small is as likely a clod or an MVS floater
])
def test_a_low_leaf_hidden_by_the_canopy_is_told_from_a_piece_of_another(azimuth, height, hidden):
    from phenomvs.segment.core import _hidden_leaves

    # leaf 0 at 8 cm, leaf 1 at 10 cm on the far side, and the small piece 2 that touches leaf 0 most
    rng = np.random.default_rng(5)
    points = np.vstack([_leaf_stub(0.0, 0.08, 400, rng), _leaf_stub(-137.5, 0.10, 400, rng),
                        _leaf_stub(azimuth, height, 20, rng)])
    group = np.repeat([0, 1, 2], [400, 400, 20])
    seeds = np.flatnonzero(np.hypot(points[:, 0], points[:, 1]) <= 0.0055)  # the points touching the stem
    foot = points * [0.0, 0.0, 1.0]
    out = _hidden_leaves(points, group, seeds, foot, partner=np.array([-1, -1, 0]),
                         candidates=np.array([False, False, True]), leaves=np.array([True, True, False]))
    assert out.tolist() == [False, False, hidden]


def test_a_patch_nearer_the_stem_than_any_leaf_is_a_leaf_whose_petiole_was_lost():
    from phenomvs.segment.core import _detached_leaves
    from phenomvs.skeleton.graph import knn_graph

    rng = np.random.default_rng(11)

    def patch(x, y, z, n):  # a flat patch of blade, 2 cm square
        return np.column_stack([x + rng.uniform(-0.01, 0.01, n), y + rng.uniform(-0.01, 0.01, n),
                                z + rng.normal(0.0, 0.0003, n)])

    a = np.radians(rng.uniform(0.0, 360.0, 3000))
    stem = np.column_stack([0.004 * np.cos(a), 0.004 * np.sin(a), rng.uniform(0.0, 0.3, 3000)])
    leaf = patch(0.06, 0.0, 0.12, 800)          # a leaf joined to the stem (its petiole is not needed here)
    lost = patch(-0.02, 0.0, 0.07, 60)           # 1 cm from the stem, 6 cm from the leaf: the lowest leaf
    cut_off = patch(0.06, 0.035, 0.12, 60)      # 1.5 cm beside the leaf's blade: a piece cut off by a hole
    points = np.vstack([leaf, lost, cut_off])
    reached = np.r_[np.ones(800, bool), np.zeros(120, bool)]
    region = np.where(reached, 0, -1)
    out, n_new = _detached_leaves(points, stem, knn_graph(points, 8, max_edge="spacing"), reached, region, 1)
    assert n_new == 1
    assert (out[800:860] == 1).all()     # a leaf of its own, numbered after the joined regions
    assert (out[860:] == 0).all()        # the blade's piece goes back to its leaf
    assert (out[:800] == 0).all()


@pytest.mark.parametrize("gap, stub_points, joined", [
    (0.005, 45, True),     # the lowest leaf's stub at the stem and its blade's patch beside it, 0.5 cm apart
    (0.025, 45, False),    # 2.5 cm apart: the patch is a leaf whose petiole was lost, beside another leaf
    (0.005, 400, False),   # beside a whole leaf: the patch is a leaf of its own
])
def test_a_detached_patch_beside_a_small_stub_at_the_stem_is_the_stubs_blade(gap, stub_points, joined):
    from phenomvs.segment.core import STUB_SHARE, _stubs_and_patches

    # 4/2007 of the sweep at 210,000 points: the canopy hides the lowest leaf, whose stub (58 analysed points)
    # touches the stem, and a patch of its blade (144 points) lies 0.7 cm beside it, joined to it by no path.
    rng = np.random.default_rng(13)
    leaf = np.column_stack([rng.uniform(0.05, 0.15, 900), rng.uniform(-0.03, 0.03, 900), np.full(900, 0.20)])
    stub = np.column_stack([rng.uniform(0.004, 0.02, stub_points), rng.uniform(-0.003, 0.003, stub_points),
                            np.full(stub_points, 0.08)])
    patch = np.column_stack([rng.uniform(0.02, 0.04, 120) + gap, rng.uniform(-0.01, 0.01, 120), np.full(120, 0.08)])
    points = np.vstack([leaf, stub, patch]) + rng.normal(0.0, 3e-4, (900 + stub_points + 120, 3))
    region = np.r_[np.zeros(900, int), np.ones(stub_points, int), np.full(120, 2)]  # region 2 is detached
    out = _stubs_and_patches(points, region, 2, STUB_SHARE * SegmentOptions().min_leaf_points)
    assert (out[:-120] == region[:-120]).all()
    assert (out[-120:] == (1 if joined else 2)).all()


def test_pca_features_at_some_points_are_theirs_among_all():
    from phenomvs.segment.features import pca_features

    points = np.random.default_rng(3).normal(size=(500, 3)) * [0.05, 0.01, 0.002]
    every = pca_features(points, 12)
    some = np.arange(0, 500, 7)
    at = pca_features(points, 12, at=some)
    for name in ("linearity", "planarity", "scattering", "verticality"):
        np.testing.assert_allclose(at[name], every[name][some])
    assert pca_features(points, 12, at=some[:0])["linearity"].shape == (0,)


@pytest.mark.parametrize("spans, joined", [
    (((-25.0, 25.0), (25.0, 75.0)), True),    # a petiole clasping the stem, parted by the tube 50 degrees round
    (((-25.0, 25.0), (25.0, 250.0)), False),  # the next leaf up, turned a node's 137.5 degrees
])
def test_touching_pieces_inserted_close_together_on_one_side_are_one_leaf(spans, joined):
    from phenomvs.segment.core import _join_split_leaves
    from phenomvs.skeleton.graph import knn_graph

    # Two fans of petiole round a vertical stem (axis x = y = 0), from 4 mm to 2 cm out and meeting along one line;
    # the second rises on round the stem to insert 5 mm higher.
    rng = np.random.default_rng(7)
    pieces, group = [], []
    for k, (start, end) in enumerate(spans):
        n = int(8 * (end - start))
        azimuth, out = np.radians(rng.uniform(start, end, n)), rng.uniform(0.004, 0.02, n)
        height = 0.0575 + 0.0001 * np.degrees(azimuth)
        pieces.append(np.column_stack([out * np.cos(azimuth), out * np.sin(azimuth), height]))
        group.append(np.full(n, k))
    q, region = np.vstack(pieces), np.concatenate(group)
    graph = knn_graph(q, 8, max_edge="spacing")
    edges = graph.tocoo()
    contact = np.sum(region[edges.row] != region[edges.col]) / 2
    assert 25 <= contact < 0.3 * np.bincount(region).min()  # in contact along a line, not held along the piece
    middle = np.radians(0.5 * sum(spans[1]))
    insertion = np.array([[0.004, 0.0, 0.06], [0.004 * np.cos(middle), 0.004 * np.sin(middle), 0.065]])
    axis = np.column_stack([np.zeros(31), np.zeros(31), np.linspace(0.0, 0.15, 31)])
    out = _join_split_leaves(q, region, np.ones(len(q), bool), graph, insertion, axis)
    assert (len(np.unique(out)) == 1) == joined


@pytest.mark.parametrize("bears_fruit, peduncle_azimuth, joined", [
    (True, 20.0, True),     # the truss's fruit rest on the blade: its peduncle took half of it
    (False, 20.0, False),   # no fruit: a leaf 12 cm higher, as close in azimuth, touching this one's blade
    (True, 137.5, False),   # fruit, but the region leaves the stem a node round: the next leaf's
])
def test_a_blade_parted_by_a_truss_resting_on_it_is_one_leaf(bears_fruit, peduncle_azimuth, joined):
    from phenomvs.segment.core import _join_split_leaves
    from phenomvs.skeleton.graph import knn_graph

    # A leaf inserted at 50 cm on a vertical stem (x = y = 0): a petiole out along x, then a blade 10 x 6 cm
    # rising outwards. The split by insertion gave the blade's one side (y > 0) to a truss's peduncle, which
    # inserts 12 cm higher and runs down to the blade (7/2002, 6/2006, 5/3002 of the sweep: 10.8-13.1 cm higher,
    # 17-31 degrees round).
    rng = np.random.default_rng(3)
    petiole = np.column_stack([np.arange(0.004, 0.05, 0.002), np.zeros(23), np.full(23, 0.50)])
    x, y = np.meshgrid(np.arange(0.05, 0.15, 0.003), np.arange(-0.0285, 0.03, 0.003))
    blade = np.column_stack([x.ravel(), y.ravel(), 0.50 + 0.2 * (x.ravel() - 0.05)])
    turn = np.radians(peduncle_azimuth)
    start = np.array([0.004 * np.cos(turn), 0.004 * np.sin(turn), 0.62])
    bend = np.array([0.05 * np.cos(turn), 0.05 * np.sin(turn), 0.60])  # out from the stem, then down to the blade
    peduncle = np.vstack([start + np.linspace(0.0, 1.0, 25)[:, None] * (bend - start),
                          bend + np.linspace(0.0, 1.0, 66)[1:, None] * (np.array([0.10, 0.015, 0.51]) - bend)])
    q = np.vstack([petiole, blade[blade[:, 1] < 0], blade[blade[:, 1] > 0], peduncle])
    q += rng.normal(0.0, 2e-4, q.shape)
    region = np.r_[np.zeros(23 + int(np.sum(blade[:, 1] < 0)), int), np.ones(int(np.sum(blade[:, 1] > 0)) + 90, int)]
    graph = knn_graph(q, 8, max_edge="spacing")
    edges = graph.tocoo()
    contact = np.sum(region[edges.row] != region[edges.col]) / 2
    assert 25 <= contact < 0.4 * np.bincount(region).min()  # touching along a cut across the blade, no wrap
    insertion = np.array([petiole[0], start])
    axis = np.column_stack([np.zeros(81), np.zeros(81), np.linspace(0.0, 0.8, 81)])
    out = _join_split_leaves(q, region, np.ones(len(q), bool), graph, insertion, axis,
                             bears_fruit=np.array([False, bears_fruit]))
    assert (len(np.unique(out)) == 1) == joined
    if joined:
        assert (out == 0).all()  # the leaf keeps the id of its own insertion, the lower one


def _chain(start: int, n: int) -> list[tuple[int, int]]:
    """Edges joining nodes start, start + 1, ..., start + n - 1 one after the other."""
    return [(start + i, start + i + 1) for i in range(n - 1)]


def test_the_stem_walk_is_not_led_into_a_leaf_by_the_junction_leaning_towards_it():
    from phenomvs.segment.stem import walk_from_stem_foot
    from phenomvs.skeleton import Skeleton

    # The level-set skeleton of a seedling (1/1000 of the sweep, cm): the stem rises straight, but the level sets
    # that hold the lowest leaf's petiole too pull the last nodes below the junction, and the junction, 5.7 mm
    # towards that leaf. From the junction the leaf (4.8 cm of skeleton) goes off 50 degrees from the vertical; the
    # stem, which carries the next leaf and the rest of the plant (8.7 cm), goes on up from a little behind it.
    stem_below = [(0.0, 0.0, z) for z in np.arange(0.2, 4.0, 0.35)] + [
        (0.01, 0.05, 4.13), (0.02, 0.07, 4.49), (0.11, 0.07, 4.84), (0.18, 0.08, 5.17), (0.57, 0.04, 5.39)]
    leaf = [(1.09, 0.01, 5.4), (1.28, 0.68, 5.6), (1.68, 0.02, 6.22), (1.92, 0.04, 6.46), (2.2, 0.05, 6.7),
            (2.43, 0.04, 6.92), (2.78, -0.06, 7.17), (3.0, -0.05, 7.27), (3.4, -0.05, 7.35), (3.8, -0.05, 7.4)]
    stem_above = [(-0.01, 0.13, 5.92), (-0.02, 0.18, 6.29), (-0.09, 0.26, 6.62)] + [
        (-0.1, 0.3, z) for z in np.arange(6.95, 11.0, 0.33)]
    next_leaf = [(-0.58, 0.72, 6.81), (-0.74, 0.88, 6.9), (-0.91, 1.03, 7.0), (-1.25, 1.27, 7.53),
                 (-1.41, 1.37, 7.65), (-1.8, 1.6, 7.8), (-2.2, 1.8, 7.9)]
    junction = len(stem_below) - 1
    first_leaf, first_above = len(stem_below), len(stem_below) + len(leaf)
    first_next = first_above + len(stem_above)
    edges = (_chain(0, len(stem_below)) + [(junction, first_leaf)] + _chain(first_leaf, len(leaf))
             + [(junction, first_above)] + _chain(first_above, len(stem_above))
             + [(first_above + 2, first_next)] + _chain(first_next, len(next_leaf)))
    nodes = 0.01 * np.array(stem_below + leaf + stem_above + next_leaf)
    walk = walk_from_stem_foot(Skeleton(nodes=nodes, edges=np.array(edges)), root=0)
    # Seen from the junction, the stem's way up turns back against the lean, and the leaf looked the straighter.
    assert not np.isin(walk, np.arange(first_leaf, first_above)).any()
    np.testing.assert_allclose(nodes[walk[-1]], nodes[first_next - 1])


def _sphere_points(centre, radius: float, n: int, rng) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return np.asarray(centre) + radius * u / np.linalg.norm(u, axis=1, keepdims=True) + rng.normal(0.0, 5e-4, (n, 3))


RIPE, UNRIPE = (0.8, 0.15, 0.1), (0.3, 0.55, 0.2)


@pytest.mark.parametrize("colour, radius, n, vox, centres", [
    (RIPE, 0.025, 500, 0.0035, [(0, 0, 0)]),
    (RIPE, 0.025, 500, 0.0035, [(0, 0, 0), (2, 0, 0)]),
    (RIPE, 0.025, 500, 0.0035, [(0, 0, 0), (1.96, 0, 0), (0.98, 1.68, -0.4)]),
    (UNRIPE, 0.01, 70, 0.0027, [(0, 0, 0)]),
    (UNRIPE, 0.01, 70, 0.0027, [(0, 0, 0), (2, 0, 0)]),
], ids=["ripe", "two ripe touching", "three ripe touching", "unripe", "two unripe touching"])
def test_touching_fruits_are_found_one_by_one(colour, radius, n, vox, centres):
    from scipy.spatial import cKDTree

    from phenomvs.segment.fruit import find_fruits

    # Fruits touching in a truss, seen all round: one candidate blob that no sphere fits (``centres`` in radii).
    # Ripe ones 5 cm across; green ones 2 cm across, sampled as the analysis subset of 5/2002 of the sweep at
    # 210,000 points, where a truss of three green fruits, none of them found, was counted a leaf.
    rng = np.random.default_rng(1)
    q = np.vstack([_sphere_points(np.array([0.0, 0.0, 0.5]) + radius * np.array(c), radius, n, rng) for c in centres])
    rgb = np.tile(colour, (len(q), 1))
    fruit = find_fruits(q, rgb, np.zeros(len(q), bool), cKDTree(q), vox, SegmentOptions())
    assert fruit.max() == len(centres)  # a fruit halved is not two
    for k in range(len(centres)):  # each sphere's points are one fruit's
        own = fruit[n * k : n * (k + 1)]
        assert np.mean(own == np.bincount(own).argmax()) > 0.95


@pytest.mark.parametrize("shape", ["rolled", "cupped"])
def test_a_curled_green_leaf_is_no_fruit_whole_or_halved(shape):
    from scipy.spatial import cKDTree

    from phenomvs.segment.fruit import find_fruits

    # Green blobs are halved to find touching unripe fruits; a curled blade's halves are no spheres seen all round:
    # a blade rolled into a tube 3 cm across, and one cupped like a bowl (a cap of a sphere 6 cm across).
    rng = np.random.default_rng(5)
    if shape == "rolled":
        turn, along = np.meshgrid(np.radians(np.arange(0.0, 250.0, 7.0)), np.arange(0.0, 0.07, 0.002))
        q = np.column_stack([0.015 * np.cos(turn.ravel()), along.ravel(), 0.5 + 0.015 * np.sin(turn.ravel())])
    else:
        u = rng.normal(size=(4000, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        q = np.array([0.0, 0.0, 0.5]) + 0.03 * u[u[:, 2] < -0.4][:800]
    q = q + rng.normal(0.0, 5e-4, q.shape)
    fruit = find_fruits(q, np.tile(UNRIPE, (len(q), 1)), np.zeros(len(q), bool), cKDTree(q), 0.0035, SegmentOptions())
    assert fruit.max() == 0


def test_a_floater_joined_to_the_stem_foot_is_no_leaf_but_a_low_leaf_piece_is():
    from phenomvs.segment.core import FLOATER_ISOTROPY, _floaters

    # At a seedling's foot (1/2005 of the sweep at 190,000 points): an MVS floater's blob, 3-7 mm in spread, and 20
    # points of the stem's surface below and above it that the tube left out, one region drawn out along the stem
    # (no ball); and a piece of leaf blade as low, 1 x 0.5 cm, as thick as its noise, sampled as the analysis
    # subset holds a surface (about one point a 0.6 mm voxel).
    rng = np.random.default_rng(11)
    blob = rng.normal([0.006, 0.0, 0.02], [0.0035, 0.004, 0.007], (40, 3))
    turn, rise = rng.uniform(-0.5, 0.5, 20), rng.uniform(0.004, 0.05, 20)
    foot = np.column_stack([0.0022 * np.cos(turn), 0.0022 * np.sin(turn), rise])
    u, v = np.meshgrid(np.arange(0.01, 0.02, 0.0006), np.arange(-0.0025, 0.0025, 0.0006))
    blade = np.column_stack([u.ravel(), v.ravel(), 0.02 + rng.normal(0.0, 0.001, u.size)])
    q = np.vstack([blob, foot, blade])
    region = np.r_[np.zeros(60, int), np.ones(len(blade), int)]
    ev = np.linalg.eigvalsh(np.cov(q[:60].T))
    assert ev[0] < FLOATER_ISOTROPY * ev[2]  # no ball: the floater rule of old missed it
    floating = _floaters(q, region, np.array([0, 1]), 0.0006, SegmentOptions())
    assert floating.tolist() == [0]


def test_a_sparse_floater_apart_from_the_plant_is_no_leaf_but_a_small_piece_of_blade_is():
    from phenomvs.segment.core import FLOATER_ISOTROPY, _floaters

    # A detached MVS floater as at 1/1006 and 1/3003 of the sweep at 210,000 points: 25 points scattered 1.5 x 3.4
    # x 4.9 mm (standard deviations), 3-4 cm up: no ball, and too thin for the rule at the stem's foot; taken for a
    # detached leaf it made a fourth node at 0.5 cm. Beside it a small piece of a young leaf's blade of as many
    # points, one a voxel on a gently curved sheet with its noise, as a voxel-thinned cloud holds it.
    vox = 0.0006
    rng = np.random.default_rng(5)
    floater = [0.01, 0.0, 0.035] + rng.normal(0.0, [0.0015, 0.0034, 0.0049], (25, 3)) @ Rotation.random(random_state=rng).as_matrix()
    u, v = np.meshgrid(np.arange(7) * vox, np.arange(4) * vox)
    u, v = u.ravel()[:25], v.ravel()[:25]
    blade = np.column_stack([u, v, 300.0 * u**2]) + [0.0, 0.02, 0.08] + rng.normal(0.0, 0.0002, (25, 3))
    q = np.vstack([floater, blade])
    region = np.r_[np.zeros(25, int), np.ones(25, int)]
    ev = np.linalg.eigvalsh(np.cov(floater.T))
    assert ev[0] < FLOATER_ISOTROPY * ev[2]  # no ball
    assert _floaters(q, region, np.array([0, 1]), vox, SegmentOptions()).tolist() == [0]
