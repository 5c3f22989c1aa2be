import json
import math

import numpy as np
import pytest

from phenomvs.evaluate import (
    DetectionScores,
    chain_edges,
    cloud_distances,
    edge_scores,
    internode_errors,
    mape,
    match_nodes,
    node_scores,
    pool_internodes,
    r2,
    segmentation_scores,
    sum_scores,
    trait_stats,
)


def test_r2_and_mape_known_values():
    m = np.array([1.0, 2.0, 3.0, 4.0])
    assert r2(m, m) == 1.0
    assert r2(m, np.full(4, 2.5)) == pytest.approx(0.0)
    assert r2(m, m + 1) == pytest.approx(1 - 4 / 5)  # no refitting: a bias costs
    assert mape(m, m * 1.1) == pytest.approx(10.0)
    assert mape([2.0], [1.0]) == pytest.approx(50.0)
    with pytest.raises(ValueError):
        mape([0.0], [1.0])
    with pytest.raises(ValueError):
        r2([1.0, 2.0], [1.0])


def test_cloud_distances():
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    b = np.vstack([a, [[0, 0, 0.5]]])
    d = cloud_distances(a, b, threshold=0.1)
    assert d.hausdorff == pytest.approx(0.5)
    assert d.precision == 1.0 and d.recall == 0.75
    assert d.f_score == pytest.approx(2 * 0.75 / 1.75)
    assert d.chamfer == pytest.approx(0.5 * (0 + 0.5 / 4))


# ----------------------------------------------------------------------------- trait_stats


def test_trait_stats_drops_missing_pairs_and_matches_hand_values():
    measured = [1.0, 2.0, 3.0, 4.0, float("nan"), 5.0]
    computed = [1.1, 2.0, 2.7, None, 3.0, 5.0]
    s = trait_stats(measured, computed)
    assert (s.n, s.n_dropped) == (4, 2)
    # kept: m = 1, 2, 3, 5 ; c = 1.1, 2, 2.7, 5
    assert s.mae == pytest.approx(0.1)
    assert s.rmse == pytest.approx(math.sqrt(0.1 / 4))
    assert s.mape == pytest.approx(100 / 4 * (0.1 / 1 + 0.3 / 3))  # measured is the reference
    assert s.r2 == pytest.approx(1 - 0.1 / 8.75)
    json.dumps(s.as_dict())


def test_trait_stats_undefined_cases():
    empty = trait_stats([float("nan"), 1.0], [2.0, None])
    assert (empty.n, empty.n_dropped) == (0, 2)
    assert all(math.isnan(v) for v in (empty.r2, empty.mape, empty.mae, empty.rmse))
    zero = trait_stats([0.0, 2.0], [1.0, 2.0])  # a count that was 0: MAPE undefined, the rest not
    assert math.isnan(zero.mape) and zero.mae == pytest.approx(0.5)
    # MAPE is relative to the measured value, not symmetric
    assert trait_stats([2.0], [1.0]).mape == pytest.approx(50.0)
    assert trait_stats([1.0], [2.0]).mape == pytest.approx(100.0)
    with pytest.raises(ValueError):
        trait_stats([1.0, 2.0], [1.0])


# ----------------------------------------------------------------------------- nodes


def test_match_skips_candidate_strictly_closer_to_another_true_node():
    true = np.array([[0.0, 0, 0], [0.03, 0, 0]])
    # p0 is A's nearest (16 mm) but B's is closer (14 mm); p1 is 18 mm from A, 35 mm from B.
    pred = np.array([[0.016, 0, 0], [0.0, 0.018, 0]])
    m = match_nodes(true, pred)
    assert m.pairs.tolist() == [[0, 1], [1, 0]]  # a plain greedy would give A p0 and leave B unmatched
    assert (m.tp, m.fp, m.fn) == (2, 0, 0)
    assert m.distances == pytest.approx([0.018, 0.014])
    # no ties, so the order of the true nodes does not change the result
    assert match_nodes(true[::-1], pred).pairs.tolist() == [[0, 0], [1, 1]]


def test_match_leaves_true_node_unmatched_when_the_free_prediction_is_closer_to_another():
    true = np.array([[0.0, 0, 0], [0.01, 0, 0]])
    pred = np.array([[0.011, 0, 0], [0.007, 0, 0]])  # both nearer B; B takes q0, q1 is 7 mm from A but 3 mm from B
    m = match_nodes(true, pred)
    assert m.pairs.tolist() == [[1, 0]]
    assert (m.tp, m.fp, m.fn) == (1, 1, 1)


def test_match_is_one_to_one_and_ties_go_to_the_earlier_true_node():
    h = 2.0**-7  # exact in binary: both true nodes are exactly h from the one prediction
    true = np.array([[0.0, 0, 0], [2 * h, 0, 0]])
    pred = np.array([[h, 0, 0]])
    m = match_nodes(true, pred)
    assert m.pairs.tolist() == [[0, 0]] and (m.tp, m.fp, m.fn) == (1, 0, 1)
    assert match_nodes(true[::-1], pred).pairs.tolist() == [[0, 0]]


def test_match_threshold_is_strict_and_counts_fp_fn():
    true = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    pred = np.array([[0.02, 0, 0], [1.0199, 0, 0], [5.0, 0, 0], [2.0, 0.001, 0]])
    m = match_nodes(true, pred, max_distance=0.02)
    assert m.pairs.tolist() == [[1, 1], [2, 3]]  # exactly 2 cm is not a match
    assert (m.tp, m.fp, m.fn) == (2, 2, 1)
    assert match_nodes(true, pred, max_distance=0.021).tp == 3
    assert (match_nodes(np.empty((0, 3)), pred).fp, match_nodes(true, np.empty((0, 3))).fn) == (4, 3)
    json.dumps(m.as_dict())


def test_node_scores_pool_counts_over_plants():
    a = match_nodes([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 0], [1, 0, 0], [7, 0, 0], [8, 0, 0]])  # 2, 2, 1
    b = match_nodes([[0, 0, 0], [1, 0, 0]], [[0, 0, 0.01]])  # 1, 0, 1
    s = node_scores([a, b])
    assert (s.tp, s.fp, s.fn) == (3, 2, 2)
    assert (s.precision, s.recall, s.f1) == pytest.approx((0.6, 0.6, 0.6))  # not the mean of 0.5 and 1.0
    assert node_scores(b).precision == 1.0
    none = DetectionScores(0, 0, 3)
    assert (none.precision, none.recall, none.f1) == (0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- edges


def test_edge_scores_found_and_not_found():
    true = np.array([[0, 0, 0], [0, 0, 0.05], [0, 0, 0.10], [0, 0, 0.15], [0.05, 0, 0.05]])
    true_edges = np.vstack([chain_edges([0, 1, 2, 3]), [[1, 4]]])
    pred = true[[4, 2, 0, 1]]  # same places, other indices; true node 3 has no prediction
    m = match_nodes(true, pred)
    assert m.pred_of_true() == {0: 2, 1: 3, 2: 1, 4: 0}
    pred_edges = np.array([[3, 2], [2, 1], [3, 0], [2, 3]])  # (2, 3) repeats (3, 2) reversed
    s = edge_scores(true_edges, pred_edges, m)
    # found: 0-1 (reversed) and 1-4; 1-2 not joined in the prediction (it has 0-2); 2-3 has an unmatched end
    assert (s.tp, s.fp, s.fn) == (2, 1, 2)
    total = sum_scores([s, edge_scores(true_edges, [[2, 3], [3, 1]], m)])  # second: 0-1 and 1-2 found
    assert (total.tp, total.fp, total.fn) == (4, 1, 4)
    assert total.precision == pytest.approx(0.8) and total.recall == pytest.approx(0.5)
    with pytest.raises(ValueError):
        edge_scores(true_edges, [[0, 9]], m)


# ----------------------------------------------------------------------------- internodes

_STEM = np.array([[0, 0, 0.0], [0, 0, 0.05], [0, 0, 0.11], [0, 0, 0.18], [0, 0, 0.26]])


def test_internodes_only_on_matched_consecutive_nodes():
    pred = np.array([[0, 0, 0.0], [0, 0, 0.054], [0, 0, 0.107], [0.1, 0, 0.18], [0, 0, 0.26]])
    m = match_nodes(_STEM, pred)
    assert m.pred_of_true() == {0: 0, 1: 1, 2: 2, 4: 4}  # true node 3 missed
    e = internode_errors(_STEM, range(5), pred, range(5), m)
    assert (e.n_matched, e.n_unmatched) == (2, 2)  # 2-3 and 3-4 touch the missed node
    assert e.true_lengths == pytest.approx([0.05, 0.06])
    assert e.pred_lengths == pytest.approx([0.054, 0.053])  # not the 0.073 + ... of the wrong node
    assert e.mae == pytest.approx(0.0055)
    assert e.mape == pytest.approx(50 * (0.004 / 0.05 + 0.007 / 0.06))
    json.dumps(e.as_dict())

    lengths = internode_errors(_STEM, range(5), pred, range(5), m, true_lengths=[0.051, 0.061, 0.07, 0.08],
                               pred_lengths=[0.055, 0.052, 0.1, 0.1])
    assert lengths.true_lengths == pytest.approx([0.051, 0.061])
    assert lengths.pred_lengths == pytest.approx([0.055, 0.052])


def test_internode_excluded_when_prediction_splits_it():
    # an extra predicted node (index 5) between the matches of true nodes 1 and 2 on the predicted stem
    pred = np.vstack([_STEM, [[0, 0, 0.08]]])
    m = match_nodes(_STEM, pred)
    assert m.tp == 5
    e = internode_errors(_STEM, range(5), pred, [0, 1, 5, 2, 3, 4], m)
    assert (e.n_matched, e.n_unmatched) == (3, 1)
    assert e.mae == pytest.approx(0.0)
    reversed_stem = internode_errors(_STEM, range(5), pred, [4, 3, 2, 5, 1, 0], m)
    assert (reversed_stem.n_matched, reversed_stem.n_unmatched) == (3, 1)
    pooled = pool_internodes([e, internode_errors(_STEM, range(5), pred, [], m)])
    assert (pooled.n_matched, pooled.n_unmatched) == (3, 5)
    assert math.isnan(internode_errors(_STEM, range(5), pred, [], m).mape)


# ----------------------------------------------------------------------------- segmentation


def test_segmentation_micro_and_macro_differ_on_imbalanced_classes():
    true = np.array([1] * 90 + [2] * 10 + [-1] * 5)
    pred = np.array([1] * 90 + [1] * 5 + [2] * 5 + [2] * 5)  # half the leaf called stem; unlabelled ignored
    s = segmentation_scores(true, pred)
    assert (s.n_points, s.n_unlabelled) == (100, 5)
    stem, leaf = s.per_class[1], s.per_class[2]
    assert (stem.tp, stem.fp, stem.fn) == (90, 5, 0) and (leaf.tp, leaf.fp, leaf.fn) == (5, 0, 5)
    assert stem.iou == pytest.approx(90 / 95) and leaf.iou == pytest.approx(0.5)
    assert (leaf.precision, leaf.recall, leaf.f1) == pytest.approx((1.0, 0.5, 2 / 3))
    assert s.micro.iou == pytest.approx(95 / 105)
    assert s.macro["iou"] == pytest.approx((90 / 95 + 0.5) / 2)
    assert s.micro.iou - s.macro["iou"] > 0.15
    assert s.micro.precision == pytest.approx(0.95) and s.micro.recall == pytest.approx(0.95)
    d = s.as_dict()
    assert d["per_class"]["2"]["name"] == "leaf"
    json.dumps(d)


def test_segmentation_absent_and_extra_classes():
    s = segmentation_scores([1, 1], [1, 4])  # a flower predicted that is not there
    assert sorted(s.per_class) == [1, 4]
    flower = s.per_class[4]
    assert flower.precision == 0.0 and math.isnan(flower.recall) and flower.iou == 0.0
    assert s.macro["iou"] == pytest.approx(0.25)
    assert s.macro["recall"] == pytest.approx(0.5)  # undefined flower recall left out of the mean
    named = segmentation_scores([1, 1], [1, 4], classes=[1, 3])  # fruit absent from both: all NaN, out of the macro
    assert math.isnan(named.per_class[3].iou)
    assert named.macro["iou"] == pytest.approx(0.5)
    assert named.per_class[1].fn == 1  # predicted as a class not scored still misses the stem
    with pytest.raises(ValueError):
        segmentation_scores([1, 2], [1])
