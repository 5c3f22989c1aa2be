"""Organ accuracy of the full pipeline on twins: nodes, edges, internodes, leaves and segmentation.

    .venv/bin/python bench/organ_sweep.py --stages 1 2 3 4 5 6 7 --seeds 21 22 [--points 150000] [--json out.json]

Each twin (random pose, MVS defects) is measured without hints by
:func:`phenomvs.pipeline.measure_plant`; its true per-point labels travel
through the pipeline under other field names, so the segmentation is scored
on the very points the pipeline kept. Predicted nodes are moved back into
the model frame (inverse of the found gravity frame and the twin's pose) and
matched to the true nodes as TomatoWUR does (2 cm). Predicted leaves are
paired with true leaves by their points (a predicted leaf is the true leaf
that holds most of its points, one to one), and per-leaf length and area are
compared on those pairs. Prints one line per twin and the pooled scores.
Leaf counts are also scored against the true leaves seen in the cloud
(SEEN_POINTS or more of their points kept): the twins' occlusion and holes
can leave a low leaf with a handful of points, which no segmentation can
count.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from phenomvs.evaluate import (
    chain_edges,
    edge_scores,
    internode_errors,
    match_nodes,
    pair_instances,
    pool_internodes,
    segmentation_scores,
    sum_scores,
)
from phenomvs.labels import Organ

TRUE_LABEL, TRUE_INSTANCE = "true_label", "true_instance"
#: A true leaf with fewer points than this in the measured cloud is not seen in it (occluded, or lost to holes): the
#: segmentation's fewest points for a leaf (:attr:`phenomvs.segment.SegmentOptions.min_leaf_points`).
SEEN_POINTS = 30


def measure_twin(stage: int, seed: int, n_points: int) -> dict:
    """Make one twin, measure it, and score its organs; a dict of per-twin numbers."""
    from phenomvs.cloud.pointcloud import PointCloud
    from phenomvs.pipeline import measure_plant
    from phenomvs.synth import make_twin

    twin = make_twin(stage, seed=seed, n_points=n_points)
    fields = {TRUE_LABEL: twin.cloud.fields["label"], TRUE_INSTANCE: twin.cloud.fields["instance"]}
    cloud = PointCloud(twin.cloud.points, colors=twin.cloud.colors, fields=fields)
    start = time.perf_counter()
    m = measure_plant(cloud)
    seconds = time.perf_counter() - start
    return score_twin(twin, m, seconds)


def score_twin(twin, m, seconds: float = float("nan")) -> dict:
    """Scores of one measurement ``m`` of ``twin`` (whose cloud carried the true labels as extra fields)."""
    truth, res = twin.truth, m.result
    plant = m.plant
    t_lab, t_ins = plant.fields[TRUE_LABEL], plant.fields[TRUE_INSTANCE]
    p_lab, p_ins = plant.fields["label"], plant.fields["instance"]
    seg = segmentation_scores(t_lab, p_lab, classes=[Organ.STEM, Organ.LEAF])
    to_model = np.linalg.inv(m.transform @ twin.pose)
    pred_nodes = np.zeros((0, 3)) if m.stem is None else np.asarray(m.stem.nodes).reshape(-1, 3)
    pred_nodes_model = pred_nodes @ to_model[:3, :3].T + to_model[:3, 3]
    true_nodes = np.asarray(truth["twin"]["node_positions"]).reshape(-1, 3)
    match = match_nodes(true_nodes, pred_nodes_model, 0.02)
    edges = edge_scores(chain_edges(range(len(true_nodes))), chain_edges(range(len(pred_nodes))), match)
    inter = internode_errors(true_nodes, range(len(true_nodes)), pred_nodes_model, range(len(pred_nodes)), match,
                             true_lengths=truth["internode_lengths"])
    leaf_pairs = pair_instances(t_lab, t_ins, p_lab, p_ins, Organ.LEAF)
    true_leaf = {leaf["id"]: leaf for leaf in truth["leaves"]}
    pred_leaf = {leaf["id"]: leaf for leaf in (res.get("leaves") or [])}
    lengths, areas = [], []
    for t_id, p_id in leaf_pairs:
        tl, pl = true_leaf.get(t_id), pred_leaf.get(p_id)
        if tl is None or pl is None:
            continue
        lengths.append((tl["length"], np.nan if pl["length"] is None else pl["length"]))
        areas.append((tl["area"], pl["area"]))
    return {
        "stage": twin.truth["twin"]["stage"], "seed": twin.truth["twin"]["seed"], "seconds": seconds,
        "node_number": (truth["node_number"], res.get("node_number")),
        "leaf_number": (truth["leaf_number"], res.get("leaf_number")),
        "leaves_seen": int(np.sum(np.bincount(t_ins[(t_lab == Organ.LEAF) & (t_ins > 0)]) >= SEEN_POINTS)),
        "fruit_count": (truth["fruit_count"], res.get("fruit_count")),
        "stem_length": (truth["stem_length"], res.get("stem_length")),
        "internode_length_mean": (truth["internode_length_mean"], res.get("internode_length_mean")),
        "nodes": match.scores.as_dict(), "edges": edges.as_dict(),
        "internodes": (inter.true_lengths.tolist(), inter.pred_lengths.tolist(), inter.n_unmatched),
        "leaf_length": lengths, "leaf_area": areas,
        "iou": {"stem": seg.per_class[Organ.STEM].iou, "leaf": seg.per_class[Organ.LEAF].iou},
        "seg_counts": {c: [seg.per_class[c].tp, seg.per_class[c].fp, seg.per_class[c].fn]
                       for c in (Organ.STEM, Organ.LEAF)},
    }


def summary(rows: list[dict]) -> dict:
    """Pooled scores over the twins: exact-count rates, node/edge P/R/F1, MAPEs, IoUs."""
    def exact(key):
        pairs = [(t, p) for t, p in (r[key] for r in rows)]
        ok = [p is not None and t == p for t, p in pairs]
        off = max((abs(t - (p or 0)) for t, p in pairs), default=0)
        return float(np.mean(ok)), int(off)

    def mape(pairs):
        a = np.array(pairs, dtype=float).reshape(-1, 2)
        good = np.isfinite(a).all(axis=1) & (a[:, 0] != 0)
        return float(100 * np.mean(np.abs(a[good, 1] - a[good, 0]) / a[good, 0])) if good.any() else float("nan")

    from phenomvs.evaluate import DetectionScores, InternodeErrors

    nodes = sum_scores(DetectionScores(r["nodes"]["tp"], r["nodes"]["fp"], r["nodes"]["fn"]) for r in rows)
    edges = sum_scores(DetectionScores(r["edges"]["tp"], r["edges"]["fp"], r["edges"]["fn"]) for r in rows)
    inter = pool_internodes(InternodeErrors(np.array(r["internodes"][0]), np.array(r["internodes"][1]),
                                            r["internodes"][2]) for r in rows)
    seg = {}
    for c, name in ((Organ.STEM, "stem"), (Organ.LEAF, "leaf")):
        tp, fp, fn = np.sum([r["seg_counts"][c] for r in rows], axis=0)
        seg[name] = float(tp / (tp + fp + fn))
    return {
        "twins": len(rows),
        "node_number_exact": exact("node_number"), "leaf_number_exact": exact("leaf_number"),
        "fruit_count_exact": exact("fruit_count"),
        "leaf_number_exact_seen": float(np.mean([r["leaf_number"][1] == r["leaves_seen"] for r in rows])),
        "fruit_count_mae": float(np.mean([abs(t - (p or 0)) for t, p in (r["fruit_count"] for r in rows)])),
        "node_p_r_f1": (nodes.precision, nodes.recall, nodes.f1),
        "edge_p_r_f1": (edges.precision, edges.recall, edges.f1),
        "internode_mape": inter.mape, "internodes_matched": inter.n_matched, "internodes_unmatched": inter.n_unmatched,
        "stem_length_mape": mape([r["stem_length"] for r in rows if r["stem_length"][1] is not None]),
        "stem_length_missing": sum(r["stem_length"][1] is None for r in rows),
        "leaf_length_mape": mape([p for r in rows for p in r["leaf_length"]]),
        "leaf_area_mape": mape([p for r in rows for p in r["leaf_area"]]),
        "leaf_pairs": sum(len(r["leaf_area"]) for r in rows),
        "iou_pooled": seg,
        "iou_min": {k: float(min(r["iou"][k] for r in rows)) for k in ("stem", "leaf")},
        "seconds_per_twin": float(np.mean([r["seconds"] for r in rows])),
    }


def row_line(r: dict) -> str:
    f = r["nodes"]
    return (f"stage {r['stage']} seed {r['seed']}: nodes {r['node_number'][1]}/{r['node_number'][0]} "
            f"leaves {r['leaf_number'][1]}/{r['leaf_number'][0]} node F1 {f['f1']:.2f} "
            f"stem IoU {r['iou']['stem']:.3f} leaf IoU {r['iou']['leaf']:.3f} "
            f"stem len {r['stem_length'][1] or float('nan'):.3f}/{r['stem_length'][0]:.3f} {r['seconds']:.1f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stages", type=int, nargs="+", default=list(range(1, 8)))
    parser.add_argument("--seeds", type=int, nargs="+", default=[21, 22])
    parser.add_argument("--points", type=int, default=150_000)
    parser.add_argument("--json", help="write rows and summary here")
    args = parser.parse_args()
    rows = []
    for seed in args.seeds:
        for stage in args.stages:
            rows.append(measure_twin(stage, seed, args.points))
            print(row_line(rows[-1]), flush=True)
    s = summary(rows)
    print(json.dumps(s, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "summary": s}, fh, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
