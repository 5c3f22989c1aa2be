"""The L1-medial skeleton (after Huang, Wu, Cohen-Or, Gong, Zhang, Li and Chen, SIGGRAPH 2013).

A random subset of the points (the samples) is pulled, step by step, to
the L1-median of the input points around each sample, while a repulsion
term, strongest along the local direction of the samples (their
"directionality"), keeps them spread along the branch instead of
collapsing to one point. The neighbourhood radius ``h`` grows each round so
that thick parts contract too; samples that already lie on a line are
frozen. The contracted samples are merged on a grid and joined by a
minimum spanning tree, whose short twigs are pruned.

This is the baseline (3DPhenoMVS' method): pure numpy, slower than
``levelset``. The simplification here: frozen samples are not traced into
explicit branch polylines, the spanning tree does the connecting.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.cloud.filters import median_spacing, voxel_downsample_indices
from phenomvs.skeleton.graph import prune_twigs, smooth_chains, spanning_tree_edges
from phenomvs.skeleton.registry import register_method
from phenomvs.skeleton.skeleton import Skeleton


@register_method("l1medial")
def l1medial_skeleton(
    points: np.ndarray,
    *,
    root: np.ndarray | int | None = None,
    up: np.ndarray = (0.0, 0.0, 1.0),
    voxel_size: float | None = None,
    n_samples: int | None = None,
    h0: float | None = None,
    h_growth: float = 0.5,
    rounds: int = 8,
    iterations: int = 12,
    mu: float = 0.35,
    freeze_sigma: float = 0.95,
    node_spacing: float | None = None,
    prune_length: float | None = None,
    smooth: int = 10,
    seed: int = 0,
) -> Skeleton:
    """Curve skeleton (metres) of points (N, 3) by L1-medial contraction.

    Options
    -------
    root, up : the base, as for ``levelset``: a point (3,) or an index into
        ``points``, default the lowest along ``up``
    voxel_size : thinning voxel (m) of the input; default 1.5x the median spacing
    n_samples : number of contracting samples; default 8 % of the thinned
        points, 150 to 1500
    h0 : first neighbourhood radius (m); default 2 d / N^(1/3) as in the
        paper (d: bounding-box diagonal), capped at 6x the point spacing
        so thin stems are not blurred into their leaves
    h_growth : each round h grows by ``h_growth * h0``
    rounds, iterations : rounds of growing h, contraction steps per round
    mu : weight of the repulsion, in [0, 0.5)
    freeze_sigma : samples whose directionality exceeds this stop moving
    node_spacing : grid (m) on which contracted samples merge into nodes;
        default h0 / 2
    prune_length : twigs shorter than this (m) go; default 2 x h0
    smooth : Laplacian smoothing passes over the tree's chains (straightens
        zigzags between samples the contraction left side by side)
    seed : random stream for the samples
    """
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    if root is not None and np.ndim(root) == 0:
        root = points[int(root)]
    spacing = median_spacing(points)
    size = 1.5 * spacing if voxel_size is None else float(voxel_size)
    q = points if size <= 0 else points[voxel_downsample_indices(points, size)]
    spacing = max(spacing, size)
    n = len(q)

    diag = float(np.linalg.norm(q.max(axis=0) - q.min(axis=0)))
    h_start = float(h0) if h0 else min(2.0 * diag / n ** (1.0 / 3.0), 6.0 * spacing)
    m = int(np.clip(0.08 * n, 150, 1500)) if n_samples is None else int(n_samples)
    m = min(m, n)
    rng = np.random.default_rng(seed)
    x = q[rng.choice(n, m, replace=False)].copy()

    q_tree = cKDTree(q)
    weight = _density_weights(q, q_tree, 2.0 * spacing)
    frozen = np.zeros(m, dtype=bool)
    h = h_start
    for _ in range(rounds):
        for _ in range(iterations):
            moving = ~frozen
            if not moving.any():
                break
            sigma = _directionality(x, h)
            new = _contract_step(x, q, q_tree, weight, sigma, h, mu)
            step = np.linalg.norm(new - x, axis=1)
            x[moving] = new[moving]
            frozen |= sigma > freeze_sigma
            if step[moving].max(initial=0.0) < 0.02 * h:
                break
        if frozen.all():
            break
        h += h_growth * h_start

    spacing_nodes = 0.5 * h_start if node_spacing is None else float(node_spacing)
    nodes = _merge_on_grid(x, spacing_nodes)
    edges = spanning_tree_edges(nodes)
    root_at = nodes @ up if root is None else -np.linalg.norm(nodes - np.asarray(root, dtype=np.float64), axis=1)
    root_node = int(np.argmin(root_at)) if root is None else int(np.argmax(root_at))
    skeleton = Skeleton(nodes=nodes, edges=edges, root=root_node)
    skeleton = prune_twigs(skeleton, 2.0 * h_start if prune_length is None else prune_length)
    return smooth_chains(skeleton, smooth)


def _theta(r: np.ndarray, h: float) -> np.ndarray:
    """The paper's fast-decaying weight exp(-r^2 / (h/2)^2), r and h in metres."""
    return np.exp(-((r / (0.5 * h)) ** 2))


def _density_weights(q: np.ndarray, tree: cKDTree, radius: float) -> np.ndarray:
    """Weight (N,) of each input point, 1 / local density, so dense patches do not pull the medians."""
    pairs = tree.sparse_distance_matrix(tree, radius, output_type="coo_matrix")
    density = 1.0 + np.bincount(pairs.row, weights=_theta(pairs.data, radius), minlength=len(q))
    return 1.0 / density


def _contract_step(
    x: np.ndarray, q: np.ndarray, q_tree: cKDTree, weight: np.ndarray, sigma: np.ndarray, h: float, mu: float
) -> np.ndarray:
    """One fixed-point step (M, 3) of the regularised L1-median with repulsion.

    Attraction: the Weiszfeld update toward the weighted L1-median of the
    input points within h. Repulsion: samples push each other apart with
    weight theta(r) / r^2, scaled by their directionality sigma, so that
    samples on a branch spread along it.
    """
    m = len(x)
    pairs = cKDTree(x).sparse_distance_matrix(q_tree, h, output_type="coo_matrix")
    i, j = pairs.row, pairs.col
    r = np.maximum(np.linalg.norm(x[i] - q[j], axis=1), 1e-9)
    alpha = weight[j] * _theta(r, h) / r
    total = np.bincount(i, weights=alpha, minlength=m)
    attract = np.column_stack([np.bincount(i, weights=alpha * q[j, a], minlength=m) for a in range(3)])
    has = total > 0
    out = x.copy()  # a sample with no input point within h stays where it is
    out[has] = attract[has] / total[has, None]

    xx = cKDTree(x).sparse_distance_matrix(cKDTree(x), h, output_type="coo_matrix")
    keep = xx.row != xx.col
    a, b = xx.row[keep], xx.col[keep]
    d = x[a] - x[b]
    r2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    beta = _theta(np.sqrt(r2), h) / r2
    beta_sum = np.bincount(a, weights=beta, minlength=m)
    push = np.column_stack([np.bincount(a, weights=beta * d[:, c], minlength=m) for c in range(3)])
    ok = has & (beta_sum > 0)
    out[ok] += mu * sigma[ok, None] * push[ok] / beta_sum[ok, None]
    return out


def _directionality(x: np.ndarray, h: float) -> np.ndarray:
    """Directionality (M,) in [1/3, 1]: the largest share of the samples' local covariance within h.

    Near 1 the neighbouring samples lie on a line (a contracted branch).
    """
    m = len(x)
    tree = cKDTree(x)
    pairs = tree.sparse_distance_matrix(tree, h, output_type="coo_matrix")
    a, b = pairs.row, pairs.col
    w = _theta(pairs.data, h)
    wsum = np.bincount(a, weights=w, minlength=m) + 1.0  # + the sample itself (row == col drops as distance 0)
    d = x[b] - x[a]
    cov = np.zeros((m, 3, 3))
    for p in range(3):
        for s in range(p, 3):
            cov[:, p, s] = cov[:, s, p] = np.bincount(a, weights=w * d[:, p] * d[:, s], minlength=m)
    cov /= wsum[:, None, None]
    eig = np.linalg.eigvalsh(cov)
    total = eig.sum(axis=1)
    sigma = np.where(total > 0, eig[:, -1] / np.where(total > 0, total, 1.0), 1.0 / 3.0)
    # A sample with fewer than two neighbours has no direction to speak of.
    few = np.bincount(a, minlength=m) < 2
    sigma[few] = 1.0 / 3.0
    return sigma


def _merge_on_grid(x: np.ndarray, cell: float) -> np.ndarray:
    """Centroids (K, 3) of the samples sharing a grid cell of ``cell`` metres."""
    keys = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)
    _, cell_of = np.unique(keys, axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    count = np.bincount(cell_of).astype(np.float64)
    return np.column_stack([np.bincount(cell_of, weights=x[:, a]) for a in range(3)]) / count[:, None]
