"""Fruit of an isolated plant: round blobs found among the analysed points, and the branches that carry them.

Part of :func:`phenomvs.segment.segment_plant`; lengths in metres, arrays over
its voxel-thinned analysis subset.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from phenomvs.segment.features import colour_features, pca_features, sphere_fit
from phenomvs.skeleton.graph import knn_graph

if TYPE_CHECKING:
    from phenomvs.segment.core import SegmentOptions

#: A point redder than this (redness r / (r + g)) has a ripe fruit's colour, and so has a blob whose median is.
RED = 0.55
#: A cap of a sphere fitted this closely (RMS residual / radius) is the seen side of a fruit, not a curled leaf.
FRUIT_CAP_RMS = 0.05
#: A point whose STALK_NEIGHBOURS nearest neighbours spread along one line more than this (linearity) is on a stalk.
STALK_LINEARITY = 0.8
STALK_NEIGHBOURS = 12
#: Share of a fruit-bearing region's other points on a stalk that makes it a truss.
STALK_SHARE = 0.09
#: A region this share of whose points are on found fruit bears fruit (on the twins: trusses 0.20-0.92; leaves that
#: fruit rest on 0.01-0.11, and 0.43 where a leaf and the truss touching it made one region).
FRUIT_SHARE = 0.2
#: ... and one at least this share fruit is a truss, stalk seen or not: its pedicels are short and hidden by the
#: fruit, and the fruit not found count among its other points (7/1002 of the sweep: 0.61 fruit, 8.9 % stalk).
TRUSS_FRUIT_SHARE = 0.5
#: A candidate blob that no sphere fits is halved this many times over, at most, to find the fruits it holds
#: (:func:`_fruits_in_blob`).
FRUIT_SPLITS = 2
#: ... and a part of a green one with fewer points than this is a crumple of a blade, not a fruit (on the twins'
#: sweep at 210,000 points the green fruits found in halves held 33-75 analysed points, the crumples taken for
#: fruit 11-28).
GREEN_PART_POINTS = 30


def trusses(q: np.ndarray, region: np.ndarray, is_fruit: np.ndarray, tree: cKDTree) -> tuple[np.ndarray, np.ndarray]:
    """Which branch regions are trusses, and which bear fruit (R,) each, R = max(number of regions, 1).

    ``region`` (M,) is each analysed point's branch (-1 for the stem),
    ``is_fruit`` (M,) whether it is on a found fruit. A region FRUIT_SHARE or
    more of whose points are fruit bears fruit; it is a truss if half of it
    is fruit (TRUSS_FRUIT_SHARE) or its other points hold a stalk
    (:func:`_stalks`); the others bearing fruit are blades that fruit rest on.
    """
    n_reg = int(region.max()) + 1 if (region >= 0).any() else 0
    truss = np.zeros(max(n_reg, 1), dtype=bool)
    carries = np.zeros(max(n_reg, 1), dtype=bool)
    if n_reg and is_fruit.any():
        reg_f = np.bincount(region[is_fruit & (region >= 0)], minlength=n_reg)
        reg_n = np.bincount(region[region >= 0], minlength=n_reg)
        carries[: n_reg] = reg_f >= FRUIT_SHARE * reg_n
        half_fruit = carries[: n_reg] & (reg_f >= TRUSS_FRUIT_SHARE * reg_n)  # a truss without the stalk test
        truss[: n_reg] = half_fruit | _stalks(q, region, is_fruit, carries[: n_reg] & ~half_fruit, tree)
    return truss, carries


def _stalks(q: np.ndarray, region: np.ndarray, is_fruit: np.ndarray, asked: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Whether each region's points beside its fruit hold a stalk (R,): a STALK_SHARE of them locally linear;
    found for the regions ``asked`` (R,) about, False for the others.

    A truss is a peduncle with fruit on pedicels; a fifth of fruit among a
    region's points (FRUIT_SHARE) is not enough to call it one, since the
    fruit of a truss hanging over a leaf rests on the blade and the split by
    insertion can give it to the leaf's region. Blades are sheets: on the
    twins the other points of leaves carrying fruit were 3-7 % linear, those
    of trusses 7-82 % (less where fruit went unfound and counts among them;
    half fruit or more is a truss without this test, TRUSS_FRUIT_SHARE).
    """
    n = len(asked)
    plain = np.flatnonzero((region >= 0) & ~is_fruit & asked[np.maximum(region, 0)])
    linear = pca_features(q, STALK_NEIGHBOURS, tree, at=plain)["linearity"] > STALK_LINEARITY
    counts = np.bincount(region[plain], minlength=n)
    return asked & (np.bincount(region[plain[linear]], minlength=n) >= STALK_SHARE * counts)


def find_fruits(q: np.ndarray, qc: np.ndarray | None, stem: np.ndarray, tree: cKDTree, vox: float,
                options: SegmentOptions) -> np.ndarray:
    """Fruit id (M,) of each analysed point ``q`` (M, 3; colours ``qc`` (M, 3) in [0, 1] or None), 0 for none,
    numbered bottom-up; the ``stem`` (M,) points are none. ``vox`` is the analysis voxel, m."""
    m = len(q)
    out = np.zeros(m, dtype=np.int32)
    dmin = options.fruit_diameter[0]
    k = int(np.clip((0.5 * dmin / vox) ** 2 * 3, 16, 60))
    f = pca_features(q, k, tree)
    col = colour_features(qc if options.use_colour else None, m)
    cand = ~stem & ((f["scattering"] > 0.05) | (col["redness"] > RED))
    idx = np.flatnonzero(cand)
    if len(idx) < 10:
        return out
    sub = knn_graph(q[idx], 8, max_edge="spacing")
    nc, cl = connected_components(sub, directed=False)
    found = []
    for c in range(nc):
        mem = idx[cl == c]
        if len(mem) < 10:
            continue
        found.extend(_fruits_in_blob(q, mem, col, options))
    if not found:
        return out
    found.sort(key=lambda cr: cr[0][2])
    best = np.full(m, np.inf)
    for i, (centre, r) in enumerate(found, start=1):
        d = np.abs(np.linalg.norm(q - centre, axis=1) - r)
        on = ~stem & (d < 0.25 * r + 2 * options.noise) & (d < best)
        out[on] = i
        best[on] = d[on]
    return out


def _fruits_in_blob(q: np.ndarray, mem: np.ndarray, col: dict, options: SegmentOptions) -> list[tuple[np.ndarray, float]]:
    """(centre (3,), radius m) of each fruit that the candidate blob ``q[mem]`` is or holds.

    Touching fruits make one blob that no sphere fits (on the twins' trusses
    two and three fruits in a row, ripe or green, which left the truss a
    leaf). A blob is halved (:func:`_halves`), up to FRUIT_SPLITS times over,
    until its parts are fruits. Each part still has to pass the whole test of
    :func:`_fruit_sphere`, which turns down the halves of a curled green leaf
    (caps seen from one side, no close fit of a sphere); a green part of
    fewer than GREEN_PART_POINTS is not tried. A fruit that failed the test
    whole for another reason halves into two caps of one sphere, which count
    once.
    """
    red = _is_red(col, mem)
    fruits: list[tuple[np.ndarray, float]] = []
    parts = [mem]
    for _ in range(1 + FRUIT_SPLITS):
        unfit = []
        for part in parts:
            fruit = _fruit_sphere(q, part, col, options)
            if fruit is None:
                unfit.append(part)
            elif all(np.linalg.norm(fruit[0] - c) > 0.5 * max(fruit[1], r) for c, r in fruits):
                fruits.append(fruit)  # touching fruits' centres lie r1 + r2 apart
        parts = [half for part in unfit if len(part) >= 20 for half in _halves(q, part)
                 if red or len(half) >= GREEN_PART_POINTS]
    return fruits


def _fruit_sphere(q: np.ndarray, mem: np.ndarray, col: dict, options: SegmentOptions) -> tuple[np.ndarray, float] | None:
    """Centre (3,) and radius (m) of the fruit that the candidate points ``q[mem]`` are, or None if they are none."""
    dmin, dmax = options.fruit_diameter
    ext = np.ptp(q[mem], axis=0).max()
    if ext < 0.6 * dmin or ext > 1.3 * dmax:
        return None
    # Refit without the worst points: the pedicel and a few stray points bend a small fruit's fit.
    centre, r, rms = sphere_fit(q[mem])
    resid = np.abs(np.linalg.norm(q[mem] - centre, axis=1) - r)
    inl = resid <= max(2.5 * float(np.median(resid)), 2.0 * options.noise)
    if inl.mean() < 0.8 or inl.sum() < 10:
        return None
    mem = mem[inl]
    centre, r, rms = sphere_fit(q[mem])
    if not (0.5 * dmin <= r <= 0.5 * dmax) or rms > options.fruit_rms * r:
        return None
    # A fruit is seen from all round: its points' directions from the centre cancel out;
    # a curled leaf is a cap (mean direction long). Red colour relaxes the test, and so does a close fit:
    # a fruit in a truss, seen from one side, is a cap too, but of a sphere (on the twins within 3-4 % of
    # its radius), and no leaf curls that round.
    u = (q[mem] - centre) / max(r, 1e-9)
    spread = float(np.linalg.norm(u.mean(axis=0)))
    red = _is_red(col, mem)
    if spread > (0.6 if red or rms < FRUIT_CAP_RMS * r else 0.35):
        return None
    return centre, r


def _is_red(col: dict, mem: np.ndarray) -> bool:
    """Whether the points ``mem`` are ripe-fruit red: their median redness (``col``, :func:`colour_features`) over RED."""
    return float(np.median(col["redness"][mem])) > RED


def _halves(q: np.ndarray, mem: np.ndarray, iterations: int = 10) -> list[np.ndarray]:
    """``mem`` (indices into ``q``) in two by 2-means, started across the points' longest axis."""
    pts = q[mem]
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    side = (pts - centre) @ vt[0] > 0
    for _ in range(iterations):
        if side.all() or not side.any():
            return []
        a, b = pts[side].mean(axis=0), pts[~side].mean(axis=0)
        new = np.linalg.norm(pts - a, axis=1) < np.linalg.norm(pts - b, axis=1)
        if (new == side).all():
            break
        side = new
    return [mem[side], mem[~side]] if side.any() and not side.all() else []
