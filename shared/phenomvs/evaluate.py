"""Evaluation core: one place for the numbers that the benchmark, the tests and the service report.

Every function here is small and pure, works on numpy arrays, and returns a frozen
dataclass with an ``as_dict()`` that ``json.dumps`` accepts (plain ``int``,
``float``, ``list`` and ``str``; undefined values are ``float('nan')``).

- Trait accuracy (TRAITS.md, "Accuracy statistics"; the paper's equations 1 to 4):
  :func:`r2`, :func:`mape` and :func:`trait_stats`. ``measured`` is the reference
  (manual or ground truth) and ``computed`` what PhenoMVS gave.
- Cloud against cloud: :func:`cloud_distances` (Hausdorff, Chamfer, F-score).
- Skeleton against skeleton, as the TomatoWUR benchmark scores it: :func:`match_nodes`,
  :func:`node_scores`, :func:`edge_scores`, :func:`internode_errors`.
- Point-level organ segmentation: :func:`segmentation_scores` (codes of :mod:`phenomvs.labels`).

Lengths and positions are metres, percentages per cent, counts plain ints.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.labels import Organ

# ----------------------------------------------------------------------------- traits


def r2(measured: np.ndarray, computed: np.ndarray) -> float:
    """Coefficient of determination ``1 - SS_res / SS_tot`` of computed against measured, no refitting."""
    measured, computed = _pair(measured, computed)
    ss_tot = float(np.sum((measured - measured.mean()) ** 2))
    ss_res = float(np.sum((measured - computed) ** 2))
    if ss_tot == 0.0:
        return 1.0 if ss_res == 0.0 else float("nan")
    return 1.0 - ss_res / ss_tot


def mape(measured: np.ndarray, computed: np.ndarray) -> float:
    """Mean absolute percentage error ``100/N * sum(|m - c| / m)``, per cent."""
    measured, computed = _pair(measured, computed)
    if np.any(measured == 0):
        raise ValueError("MAPE is undefined where a measured value is 0")
    return float(100.0 * np.mean(np.abs(measured - computed) / np.abs(measured)))


@dataclass(frozen=True)
class TraitStats:
    """Accuracy of one trait over the pairs that had both values.

    ``r2`` (1), ``mape`` (per cent), ``mae`` and ``rmse`` (the trait's unit) over ``n``
    pairs; ``n_dropped`` pairs were left out because either value was missing
    (NaN, None or infinite). A statistic that is undefined is NaN: all of them when
    ``n == 0``, ``mape`` where a measured value is 0, ``r2`` where the measured
    values do not vary and the computed ones differ from them (see :func:`r2`).
    """

    r2: float
    mape: float
    mae: float
    rmse: float
    n: int
    n_dropped: int

    def as_dict(self) -> dict:
        return asdict(self)


def trait_stats(measured, computed) -> TraitStats:
    """R², MAPE, MAE and RMSE of ``computed`` against the reference ``measured``.

    Both are sequences of the same length N (numbers, NaN or None). A pair where
    either value is NaN, None or infinite is dropped and counted in ``n_dropped``;
    the statistics use the rest. Never raises for an empty or all-missing input
    (the statistics are then NaN, ``n`` 0), only for lengths that differ.
    """
    m = np.asarray(measured, dtype=np.float64).reshape(-1)
    c = np.asarray(computed, dtype=np.float64).reshape(-1)
    if m.shape != c.shape:
        raise ValueError(f"measured and computed need the same length, got {m.size} and {c.size}")
    keep = np.isfinite(m) & np.isfinite(c)
    n, n_dropped = int(keep.sum()), int((~keep).sum())
    if n == 0:
        nan = float("nan")
        return TraitStats(r2=nan, mape=nan, mae=nan, rmse=nan, n=0, n_dropped=n_dropped)
    m, c = m[keep], c[keep]
    err = c - m
    return TraitStats(
        r2=r2(m, c),
        mape=float("nan") if np.any(m == 0) else mape(m, c),
        mae=float(np.mean(np.abs(err))),
        rmse=float(np.sqrt(np.mean(err**2))),
        n=n,
        n_dropped=n_dropped,
    )


# ----------------------------------------------------------------------------- clouds


@dataclass(frozen=True)
class CloudDistances:
    """Distances (m) between a computed cloud A and a reference cloud B.

    ``hausdorff = max(h(A,B), h(B,A))``; ``chamfer`` the mean of the two mean
    nearest-neighbour distances; ``precision`` / ``recall`` / ``f_score`` the
    fractions within ``threshold`` (A near B, B near A, their harmonic mean).
    """

    hausdorff: float
    chamfer: float
    precision: float
    recall: float
    f_score: float
    threshold: float

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_distances(cls, a_to_b: np.ndarray, b_to_a: np.ndarray, threshold: float = 0.003) -> CloudDistances:
        """The scores of A's distances to B (N,) and B's to A (M,), m: nearest points, or a surface's."""
        a_to_b, b_to_a = np.asarray(a_to_b, dtype=float), np.asarray(b_to_a, dtype=float)
        precision = float(np.mean(a_to_b <= threshold))
        recall = float(np.mean(b_to_a <= threshold))
        f_score = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        return cls(hausdorff=float(max(a_to_b.max(), b_to_a.max())),
                   chamfer=float(0.5 * (a_to_b.mean() + b_to_a.mean())),
                   precision=precision, recall=recall, f_score=f_score, threshold=threshold)


def cloud_distances(a: np.ndarray, b: np.ndarray, threshold: float = 0.003) -> CloudDistances:
    """Hausdorff, Chamfer and F-score at ``threshold`` metres between (N, 3) and (M, 3) clouds."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("both clouds need points")
    a_to_b, _ = cKDTree(b).query(a, k=1)
    b_to_a, _ = cKDTree(a).query(b, k=1)
    return CloudDistances.from_distances(a_to_b, b_to_a, threshold)


# ----------------------------------------------------------------------------- skeletons


@dataclass(frozen=True)
class DetectionScores:
    """True/false positives and false negatives, and the precision, recall and F1 they give.

    Summable over plants: ``a + b`` (or :func:`sum_scores`) adds the counts and
    recomputes the ratios from the sums, as TomatoWUR pools its plants. As there,
    a ratio whose denominator is 0 is 0.0 (no predictions: precision 0; nothing to
    find: recall 0), and F1 is 0.0 when precision and recall are both 0.
    """

    tp: int
    fp: int
    fn: int

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp > 0 else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn > 0 else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def __add__(self, other: DetectionScores) -> DetectionScores:
        return DetectionScores(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    def as_dict(self) -> dict:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn,
                "precision": self.precision, "recall": self.recall, "f1": self.f1}


def sum_scores(scores: Iterable[DetectionScores]) -> DetectionScores:
    """Pool per-plant :class:`DetectionScores` by summing TP, FP and FN (an empty iterable gives 0, 0, 0)."""
    total = DetectionScores(0, 0, 0)
    for s in scores:
        total = total + s
    return total


@dataclass(frozen=True, eq=False)
class NodeMatch:
    """One-to-one matching of a plant's true nodes to its predicted nodes.

    ``pairs`` (K, 2) int: rows ``[true index, predicted index]``, in the order of the
    true nodes; ``distances`` (K,) metres between the two nodes of each pair.
    ``tp = K``, ``fp = n_pred - K`` (predicted nodes left unmatched), ``fn = n_true - K``.
    """

    pairs: np.ndarray
    distances: np.ndarray
    n_true: int
    n_pred: int
    max_distance: float

    @property
    def tp(self) -> int:
        return int(len(self.pairs))

    @property
    def fp(self) -> int:
        return self.n_pred - self.tp

    @property
    def fn(self) -> int:
        return self.n_true - self.tp

    @property
    def scores(self) -> DetectionScores:
        return DetectionScores(self.tp, self.fp, self.fn)

    def pred_of_true(self) -> dict[int, int]:
        """``{true index: matched predicted index}`` for the matched true nodes."""
        return {int(t): int(p) for t, p in self.pairs}

    def as_dict(self) -> dict:
        return {
            "pairs": self.pairs.tolist(),
            "distances": self.distances.tolist(),
            "n_true": self.n_true,
            "n_pred": self.n_pred,
            "max_distance": self.max_distance,
            **self.scores.as_dict(),
        }


def match_nodes(true_nodes: np.ndarray, predicted: np.ndarray, max_distance: float = 0.02) -> NodeMatch:
    """Match predicted nodes (P, 3) to true nodes (T, 3), metres, as the TomatoWUR benchmark does.

    For each true node, **in the order given**, the candidates are the predicted
    nodes strictly nearer than ``max_distance`` (TomatoWUR's ``distance < threshold``),
    nearest first. The true node takes the first candidate that is unused and not
    strictly closer to another true node; if none qualifies it stays unmatched (FN).
    Predicted nodes left over are FP.

    Why the given order: it is the benchmark's, and the result does not depend on
    it except at exact distance ties. A predicted node can only be taken by a true
    node that is (one of) the nearest to it, so without ties no two true nodes
    ever compete for the same prediction; at a tie the earlier true node wins.

    One consequence, also the benchmark's: a true node can stay unmatched although
    an unused prediction lies within ``max_distance``, when that prediction is
    nearer to another true node (which may itself have matched something else).
    """
    t = np.asarray(true_nodes, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(predicted, dtype=np.float64).reshape(-1, 3)
    pairs: list[tuple[int, int]] = []
    dists: list[float] = []
    if len(t) and len(p):
        d = np.linalg.norm(t[:, None, :] - p[None, :, :], axis=2)  # (T, P)
        nearest_true = d.min(axis=0)  # (P,) distance of each prediction to its nearest true node
        used = np.zeros(len(p), dtype=bool)
        for i in range(len(t)):
            cand = np.flatnonzero(d[i] < max_distance)
            for j in cand[np.argsort(d[i, cand], kind="stable")]:
                if used[j] or nearest_true[j] < d[i, j]:
                    continue
                used[j] = True
                pairs.append((i, int(j)))
                dists.append(float(d[i, j]))
                break
    return NodeMatch(
        pairs=np.asarray(pairs, dtype=np.int64).reshape(-1, 2),
        distances=np.asarray(dists, dtype=np.float64),
        n_true=len(t),
        n_pred=len(p),
        max_distance=float(max_distance),
    )


def node_scores(matches: NodeMatch | Iterable[NodeMatch]) -> DetectionScores:
    """Node precision, recall and F1 with TP, FP and FN summed over the plants' matches."""
    if isinstance(matches, NodeMatch):
        matches = [matches]
    return sum_scores(m.scores for m in matches)


def chain_edges(sequence: Sequence[int]) -> np.ndarray:
    """Edges (len - 1, 2) joining consecutive nodes of a path, e.g. a main stem bottom to top."""
    s = np.asarray(sequence, dtype=np.int64).reshape(-1)
    return np.stack([s[:-1], s[1:]], axis=1) if len(s) > 1 else np.empty((0, 2), dtype=np.int64)


def edge_scores(true_edges: np.ndarray, pred_edges: np.ndarray, match: NodeMatch) -> DetectionScores:
    """Edge TP, FP and FN of one plant's skeleton, undirected, as TomatoWUR counts them.

    ``true_edges`` (E, 2) and ``pred_edges`` (F, 2) are node index pairs into the
    true and predicted nodes of ``match``. A true edge is found (TP) when both its
    ends are matched and the two matched predicted nodes are joined by a predicted
    edge, either way round. ``fn = E - tp``, ``fp = F - tp``. Repeated edges (also
    reversed) and self-loops are dropped first. Sum plants with :func:`sum_scores`.
    """
    true_set = _edge_set(true_edges, match.n_true, "true_edges")
    pred_set = _edge_set(pred_edges, match.n_pred, "pred_edges")
    to_pred = match.pred_of_true()
    tp = 0
    for a, b in true_set:
        if a in to_pred and b in to_pred:
            pa, pb = to_pred[a], to_pred[b]
            if (min(pa, pb), max(pa, pb)) in pred_set:
                tp += 1
    return DetectionScores(tp=tp, fp=len(pred_set) - tp, fn=len(true_set) - tp)


@dataclass(frozen=True, eq=False)
class InternodeErrors:
    """Internode lengths (m) compared only where the skeletons agree.

    ``true_lengths`` and ``pred_lengths`` (K,) for the ``n_matched`` internodes whose
    two true nodes matched predicted nodes that are consecutive on the predicted
    main stem; ``n_unmatched`` true internodes could not be compared. ``mape``
    (per cent) and ``mae`` (m) are over the matched ones (NaN when none).
    Pool plants with :func:`pool_internodes`.
    """

    true_lengths: np.ndarray
    pred_lengths: np.ndarray
    n_unmatched: int

    @property
    def n_matched(self) -> int:
        return int(len(self.true_lengths))

    @property
    def stats(self) -> TraitStats:
        return trait_stats(self.true_lengths, self.pred_lengths)

    @property
    def mape(self) -> float:
        return self.stats.mape

    @property
    def mae(self) -> float:
        return self.stats.mae

    def as_dict(self) -> dict:
        s = self.stats
        return {
            "true_lengths": self.true_lengths.tolist(),
            "pred_lengths": self.pred_lengths.tolist(),
            "n_matched": self.n_matched,
            "n_unmatched": self.n_unmatched,
            "mape": s.mape,
            "mae": s.mae,
        }


def internode_errors(
    true_nodes: np.ndarray,
    true_stem: Sequence[int],
    pred_nodes: np.ndarray,
    pred_stem: Sequence[int],
    match: NodeMatch,
    true_lengths: Sequence[float] | None = None,
    pred_lengths: Sequence[float] | None = None,
) -> InternodeErrors:
    """Compare internode lengths on the main stem where both skeletons have the internode.

    ``true_nodes`` (T, 3) and ``pred_nodes`` (P, 3) metres, the nodes ``match`` was
    made on; ``true_stem`` and ``pred_stem`` the main-stem node indices into them,
    bottom to top (the truth's ``twin.node_positions`` are already such a sequence:
    ``true_stem = range(len(nodes))``). True internode k joins ``true_stem[k]`` and
    ``true_stem[k + 1]``. It is compared when both nodes are matched and their
    predicted nodes are consecutive on ``pred_stem`` (either way round), i.e. the
    prediction has that same internode, as TomatoWUR compares a trait only on a
    found edge; otherwise it counts in ``n_unmatched`` and gives no error.

    Lengths are the straight distances between the two nodes, unless
    ``true_lengths`` (len(true_stem) - 1,) or ``pred_lengths`` (len(pred_stem) - 1,)
    give them per internode (e.g. the truth's ``internode_lengths``, or lengths
    measured along a curved stem); ``pred_lengths[k]`` belongs to the predicted
    internode between ``pred_stem[k]`` and ``pred_stem[k + 1]``.
    """
    t = np.asarray(true_nodes, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(pred_nodes, dtype=np.float64).reshape(-1, 3)
    ts = [int(i) for i in true_stem]
    ps = [int(i) for i in pred_stem]
    if true_lengths is not None and len(true_lengths) != max(len(ts) - 1, 0):
        raise ValueError("true_lengths needs one length per true internode (len(true_stem) - 1)")
    if pred_lengths is not None and len(pred_lengths) != max(len(ps) - 1, 0):
        raise ValueError("pred_lengths needs one length per predicted internode (len(pred_stem) - 1)")
    position = {node: k for k, node in enumerate(ps)}  # predicted node -> place on the predicted stem
    to_pred = match.pred_of_true()
    got_true: list[float] = []
    got_pred: list[float] = []
    n_unmatched = 0
    for k in range(len(ts) - 1):
        a, b = ts[k], ts[k + 1]
        pa, pb = to_pred.get(a), to_pred.get(b)
        ka, kb = position.get(pa), position.get(pb)
        if ka is None or kb is None or abs(ka - kb) != 1:
            n_unmatched += 1
            continue
        lo = min(ka, kb)
        got_true.append(float(true_lengths[k]) if true_lengths is not None else float(np.linalg.norm(t[a] - t[b])))
        got_pred.append(float(pred_lengths[lo]) if pred_lengths is not None else float(np.linalg.norm(p[pa] - p[pb])))
    return InternodeErrors(
        true_lengths=np.asarray(got_true, dtype=np.float64),
        pred_lengths=np.asarray(got_pred, dtype=np.float64),
        n_unmatched=n_unmatched,
    )


def pool_internodes(errors: Iterable[InternodeErrors]) -> InternodeErrors:
    """Join the matched internodes and the unmatched counts of several plants."""
    errors = list(errors)
    return InternodeErrors(
        true_lengths=np.concatenate([e.true_lengths for e in errors]) if errors else np.empty(0),
        pred_lengths=np.concatenate([e.pred_lengths for e in errors]) if errors else np.empty(0),
        n_unmatched=sum(e.n_unmatched for e in errors),
    )


# ----------------------------------------------------------------------------- segmentation


@dataclass(frozen=True)
class ClassScores:
    """Point counts and scores of one organ class; a ratio whose denominator is 0 is NaN.

    ``support`` = TP + FN, the labelled points of the class in the truth.
    ``iou = tp / (tp + fp + fn)``.
    """

    tp: int
    fp: int
    fn: int
    precision: float
    recall: float
    f1: float
    iou: float

    @property
    def support(self) -> int:
        return self.tp + self.fn

    @classmethod
    def from_counts(cls, tp: int, fp: int, fn: int) -> ClassScores:
        precision = _ratio(tp, tp + fp)
        recall = _ratio(tp, tp + fn)
        return cls(tp=tp, fp=fp, fn=fn, precision=precision, recall=recall,
                   f1=_ratio(2 * tp, 2 * tp + fp + fn), iou=_ratio(tp, tp + fp + fn))

    def as_dict(self) -> dict:
        return {**asdict(self), "support": self.support}


@dataclass(frozen=True)
class SegmentationScores:
    """Per-class and averaged point segmentation scores.

    ``per_class`` maps class code to :class:`ClassScores`. ``micro`` scores the
    TP, FP and FN summed over the classes (each point weighs the same, so large
    classes dominate); ``macro`` holds the means of the per-class precision,
    recall, F1 and IoU, over the classes where each is defined (each class weighs
    the same). ``n_points`` labelled points were scored, ``n_unlabelled`` ignored.
    """

    per_class: dict[int, ClassScores]
    micro: ClassScores
    macro: dict[str, float] = field(default_factory=dict)
    n_points: int = 0
    n_unlabelled: int = 0

    def as_dict(self) -> dict:
        return {
            "per_class": {str(c): {"name": _class_name(c), **s.as_dict()} for c, s in self.per_class.items()},
            "micro": self.micro.as_dict(),
            "macro": dict(self.macro),
            "n_points": self.n_points,
            "n_unlabelled": self.n_unlabelled,
        }


def segmentation_scores(
    true_labels: np.ndarray, pred_labels: np.ndarray, classes: Iterable[int] | None = None
) -> SegmentationScores:
    """Per-class precision, recall, F1 and IoU of predicted point labels (N,) against true ones (N,).

    Codes are :class:`phenomvs.labels.Organ`'s. Points whose true label is < 0 are
    unlabelled and left out. ``classes`` are the codes scored (default: every code
    found among the labelled points, in truth or prediction, sorted). For class c,
    over the labelled points: TP true c and predicted c, FP predicted c but true
    something else, FN true c but predicted something else (any code, including
    one not in ``classes`` or a negative one). Pool plants by concatenating their
    labels first. A per-class ratio whose denominator is 0 is NaN and is left out
    of the macro mean (which is NaN when no class defines it).
    """
    t = np.asarray(true_labels).reshape(-1)
    p = np.asarray(pred_labels).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"true_labels and pred_labels need the same length, got {t.size} and {p.size}")
    labelled = t >= 0
    t, p = t[labelled].astype(np.int64), p[labelled].astype(np.int64)
    if classes is None:
        classes = sorted(set(np.unique(t).tolist()) | set(np.unique(p[p >= 0]).tolist()))
    per_class: dict[int, ClassScores] = {}
    for c in classes:
        c = int(c)
        is_t, is_p = t == c, p == c
        tp = int(np.sum(is_t & is_p))
        per_class[c] = ClassScores.from_counts(tp, int(np.sum(is_p)) - tp, int(np.sum(is_t)) - tp)
    micro = ClassScores.from_counts(
        sum(s.tp for s in per_class.values()),
        sum(s.fp for s in per_class.values()),
        sum(s.fn for s in per_class.values()),
    )
    macro = {}
    for name in ("precision", "recall", "f1", "iou"):
        values = [getattr(s, name) for s in per_class.values() if not np.isnan(getattr(s, name))]
        macro[name] = float(np.mean(values)) if values else float("nan")
    return SegmentationScores(
        per_class=per_class, micro=micro, macro=macro, n_points=int(labelled.sum()), n_unlabelled=int((~labelled).sum())
    )


def pair_instances(true_label: np.ndarray, true_instance: np.ndarray, pred_label: np.ndarray,
                   pred_instance: np.ndarray, organ: int) -> list[tuple[int, int]]:
    """One-to-one (true id, predicted id) pairs of the organs of class ``organ``, by their points.

    Arrays (N,), the same points. Over the points that both call ``organ``
    (instance > 0 on both sides), each predicted organ is paired with the true
    organ holding most of its points, kept only where that true organ's points
    also go mostly to it (mutual majority). A merged or split organ so pairs
    once at most; per-organ traits are compared on the pairs.
    """
    tl, ti = np.asarray(true_label).reshape(-1), np.asarray(true_instance).reshape(-1)
    pl, pi = np.asarray(pred_label).reshape(-1), np.asarray(pred_instance).reshape(-1)
    if not (len(tl) == len(ti) == len(pl) == len(pi)):
        raise ValueError("true and predicted labels and instances need the same length")
    both = (tl == organ) & (pl == organ) & (ti > 0) & (pi > 0)
    if not both.any():
        return []
    t_ids, t_idx = np.unique(ti[both], return_inverse=True)
    p_ids, p_idx = np.unique(pi[both], return_inverse=True)
    counts = np.zeros((len(t_ids), len(p_ids)), dtype=np.int64)
    np.add.at(counts, (t_idx.reshape(-1), p_idx.reshape(-1)), 1)
    best_true = np.argmax(counts, axis=0)  # per predicted organ
    best_pred = np.argmax(counts, axis=1)  # per true organ
    return [(int(t_ids[t]), int(p_ids[p])) for p, t in enumerate(best_true) if best_pred[t] == p]


# ----------------------------------------------------------------------------- helpers


def _pair(measured, computed) -> tuple[np.ndarray, np.ndarray]:
    measured = np.asarray(measured, dtype=np.float64).reshape(-1)
    computed = np.asarray(computed, dtype=np.float64).reshape(-1)
    if measured.shape != computed.shape or len(measured) == 0:
        raise ValueError("measured and computed need the same, non-zero length")
    return measured, computed


def _ratio(num: int, den: int) -> float:
    return num / den if den > 0 else float("nan")


def _class_name(code: int) -> str:
    try:
        return Organ(code).name.lower()
    except ValueError:
        return str(code)


def _edge_set(edges, n_nodes: int, what: str) -> set[tuple[int, int]]:
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(e) and (e.min() < 0 or e.max() >= n_nodes):
        raise ValueError(f"{what} refer to nodes outside 0..{n_nodes - 1}")
    return {(int(min(a, b)), int(max(a, b))) for a, b in e if a != b}
