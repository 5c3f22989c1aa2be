"""Accuracy statistics of TRAITS.md: R², MAPE, and distances between clouds.

``measured`` is the reference (manual or ground truth) and ``computed`` what
PhenoMVS gave, as in the paper's equations 1 to 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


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


def cloud_distances(a: np.ndarray, b: np.ndarray, threshold: float = 0.003) -> CloudDistances:
    """Hausdorff, Chamfer and F-score at ``threshold`` metres between (N, 3) and (M, 3) clouds."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("both clouds need points")
    a_to_b, _ = cKDTree(b).query(a, k=1)
    b_to_a, _ = cKDTree(a).query(b, k=1)
    precision = float(np.mean(a_to_b <= threshold))
    recall = float(np.mean(b_to_a <= threshold))
    f_score = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return CloudDistances(
        hausdorff=float(max(a_to_b.max(), b_to_a.max())),
        chamfer=float(0.5 * (a_to_b.mean() + b_to_a.mean())),
        precision=precision,
        recall=recall,
        f_score=f_score,
        threshold=threshold,
    )


def _pair(measured, computed) -> tuple[np.ndarray, np.ndarray]:
    measured = np.asarray(measured, dtype=np.float64).reshape(-1)
    computed = np.asarray(computed, dtype=np.float64).reshape(-1)
    if measured.shape != computed.shape or len(measured) == 0:
        raise ValueError("measured and computed need the same, non-zero length")
    return measured, computed
