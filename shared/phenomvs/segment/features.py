"""Per-point geometric and colour features: local PCA shape measures at a scale, excess green, redness."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.cloud.ground import excess_green


def pca_features(points: np.ndarray, k: int, tree: cKDTree | None = None,
                 at: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Shape of each point's ``k``-neighbourhood from its covariance eigenvalues l1 >= l2 >= l3.

    ``linearity`` (l1-l2)/l1, ``planarity`` (l2-l3)/l1, ``scattering`` l3/l1,
    ``verticality`` |z| of the main direction (1 vertical), ``normal`` (N, 3)
    the direction of least spread, each (N,). ``tree`` is one of ``points``;
    ``at`` (indices into ``points``) asks for those points' shapes only (each
    among all the points), and the arrays are then (len(at),).
    """
    k = int(min(k, len(points)))
    tree = cKDTree(points) if tree is None else tree
    centres = points if at is None else points[at]
    n = len(centres)
    _, idx = tree.query(centres, k=k)
    idx = idx.reshape(n, k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb) / k
    w, v = np.linalg.eigh(cov)  # ascending
    l3, l2, l1 = (np.maximum(w[:, i], 0.0) for i in range(3))
    l1 = np.maximum(l1, 1e-18)
    return {
        "linearity": (l1 - l2) / l1,
        "planarity": (l2 - l3) / l1,
        "scattering": l3 / l1,
        "verticality": np.abs(v[:, 2, 2]),
        "normal": v[:, :, 0],
    }


def colour_features(colors: np.ndarray | None, n: int) -> dict[str, np.ndarray]:
    """``excess_green`` (as :func:`phenomvs.cloud.ground.excess_green`) and ``redness`` r/(r+g),
    each (N,); 0 and 0.5 where colours are missing."""
    if colors is None:
        return {"excess_green": np.zeros(n), "redness": np.full(n, 0.5)}
    c = np.asarray(colors, dtype=np.float64)
    r, g = c[:, 0], c[:, 1]
    return {"excess_green": excess_green(c), "redness": r / np.maximum(r + g, 1e-6)}


def sphere_fit(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares sphere through points (M, 3): centre (3,), radius (m) and RMS residual (m)."""
    a = np.column_stack([2 * points, np.ones(len(points))])
    b = (points**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:3]
    radius = float(np.sqrt(max(sol[3] + centre @ centre, 0.0)))
    resid = np.linalg.norm(points - centre, axis=1) - radius
    return centre, radius, float(np.sqrt(np.mean(resid**2)))
