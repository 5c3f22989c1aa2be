"""Spatial interpolation of sensor values over the floor plan: IDW and ordinary kriging.

Both take sensor positions ``xy`` (N, 2) metres, their values (N,), and query positions
(M, 2), and return (M,) estimates. :func:`leave_one_out` scores a method by predicting
each sensor from the others (the error a map has away from its sensors).

- :func:`idw`: inverse distance weighting, ``w_i = 1 / d_i^power`` over the
  ``neighbours`` nearest sensors (all by default); exact at a sensor.
- :func:`ordinary_kriging`: the best linear unbiased estimate under a stationary
  variogram (exponential, spherical or Gaussian, with nugget) fitted to the empirical
  semivariogram by weighted least squares; also gives the kriging standard deviation.
  Exact at a sensor when the fitted nugget is 0, smoothing otherwise. With
  ``drift="linear"`` (method ``universal``) the mean is a plane instead of a constant:
  universal kriging, exact for a linear gradient across the house.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from phenomvs.errors import PhenoMVSError

METHODS = ("idw", "kriging", "universal")


def _check(xy, values, query) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    query = np.asarray(query, dtype=np.float64).reshape(-1, 2)
    if len(xy) != len(values):
        raise PhenoMVSError(f"{len(xy)} sensor positions but {len(values)} values")
    if len(xy) == 0:
        raise PhenoMVSError("interpolation needs at least one sensor")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(values)) and np.all(np.isfinite(query))):
        raise PhenoMVSError("sensor positions, values and query positions must be finite")
    return xy, values, query


def idw(xy, values, query, power: float = 2.0, neighbours: int | None = None) -> np.ndarray:
    """Inverse-distance-weighted estimate at ``query`` (M, 2) from sensors ``xy`` (N, 2), ``values`` (N,).

    ``power`` > 0 (2 is Shepard's choice; larger is more local); ``neighbours`` the
    number of nearest sensors used (None: all). A query on a sensor (closer than
    1 µm) takes that sensor's value (the mean of coincident ones).
    """
    xy, values, query = _check(xy, values, query)
    if not power > 0:
        raise PhenoMVSError(f"IDW power must be positive, got {power}")
    k = len(xy) if neighbours is None else int(neighbours)
    if k < 1:
        raise PhenoMVSError(f"IDW needs at least one neighbour, got {neighbours}")
    k = min(k, len(xy))
    dist, index = cKDTree(xy).query(query, k=k)
    dist, index = dist.reshape(len(query), k), index.reshape(len(query), k)
    on_sensor = dist < 1e-6
    with np.errstate(divide="ignore"):
        weights = np.where(on_sensor.any(axis=1, keepdims=True), on_sensor.astype(np.float64), dist ** -power)
    return np.sum(weights * values[index], axis=1) / np.sum(weights, axis=1)


# ----------------------------------------------------------------------------- kriging

VARIOGRAMS = ("exponential", "spherical", "gaussian")


def variogram_model(kind: str, h: np.ndarray, nugget: float, sill: float, range_: float) -> np.ndarray:
    """Semivariance at lags ``h`` (m): ``nugget + sill * f(h / range_)``; 0 at h = 0.

    ``range_`` is the practical range (where the model reaches 95 % of ``sill``, or the
    sill itself for the spherical model).
    """
    h = np.asarray(h, dtype=np.float64)
    r = h / max(range_, 1e-12)
    if kind == "exponential":
        shape = 1.0 - np.exp(-3.0 * r)
    elif kind == "gaussian":
        shape = 1.0 - np.exp(-3.0 * r**2)
    elif kind == "spherical":
        shape = np.where(r < 1.0, 1.5 * r - 0.5 * r**3, 1.0)
    else:
        raise PhenoMVSError(f"variogram must be one of {', '.join(VARIOGRAMS)}, got {kind!r}")
    return np.where(h > 0, nugget + sill * shape, 0.0)


@dataclass(frozen=True)
class Variogram:
    """A fitted variogram: ``kind``, ``nugget`` and ``sill`` (unit²), ``range`` (m)."""

    kind: str
    nugget: float
    sill: float
    range: float

    def __call__(self, h: np.ndarray) -> np.ndarray:
        return variogram_model(self.kind, h, self.nugget, self.sill, self.range)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "nugget": self.nugget, "sill": self.sill, "range": self.range}


def empirical_variogram(xy, values, bins: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Binned semivariance ``0.5 * mean((z_i - z_j)^2)`` of sensor pairs.

    Returns ``(lag centres (B,) m, semivariance (B,), pairs per bin (B,))`` over lags up
    to half the largest distance (the usual limit: longer lags have few pairs); empty
    bins are dropped.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    i, j = np.triu_indices(len(xy), k=1)
    h = np.linalg.norm(xy[i] - xy[j], axis=1)
    g = 0.5 * (values[i] - values[j]) ** 2
    keep = h > 0
    h, g = h[keep], g[keep]
    if len(h) == 0:
        return np.empty(0), np.empty(0), np.empty(0, dtype=np.int64)
    edges = np.linspace(0.0, 0.5 * h.max() if len(h) > 2 else h.max(), bins + 1)
    which = np.clip(np.searchsorted(edges, h, side="right") - 1, 0, bins - 1)
    inside = h <= edges[-1]
    counts = np.bincount(which[inside], minlength=bins)
    sums_h = np.bincount(which[inside], weights=h[inside], minlength=bins)
    sums_g = np.bincount(which[inside], weights=g[inside], minlength=bins)
    full = counts > 0
    return sums_h[full] / counts[full], sums_g[full] / counts[full], counts[full]


def fit_variogram(xy, values, kind: str = "exponential", bins: int = 8) -> Variogram:
    """Fit ``kind`` to the empirical variogram, pairs-weighted least squares (Cressie's weights).

    Parameters are kept physical: nugget and sill >= 0, range between the smallest
    sensor spacing and twice the largest distance. Needs at least 3 sensors.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(xy) < 3:
        raise PhenoMVSError(f"kriging needs at least 3 sensors, got {len(xy)} (use idw)")
    variance = float(np.var(values))
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    d_max = float(d.max())
    d_min = float(d[d > 0].min()) if np.any(d > 0) else 1.0
    if variance == 0 or d_max == 0:
        return Variogram(kind, 0.0, 0.0, max(d_max, 1.0))
    lags, gamma, counts = empirical_variogram(xy, values, bins)
    if len(lags) < 2:
        return Variogram(kind, 0.0, variance, d_max)

    def residuals(p):
        model = variogram_model(kind, lags, p[0], p[1], p[2])
        return np.sqrt(counts) * (gamma - model) / np.maximum(model, 1e-12 * variance)

    start = np.array([0.05 * variance, variance, 0.5 * d_max])
    low, high = [0.0, 1e-9 * variance, d_min], [2.0 * variance, 10.0 * variance, 2.0 * d_max]
    start = np.clip(start, low, high)
    fit = least_squares(residuals, start, bounds=(low, high))
    nugget, sill, range_ = (float(v) for v in fit.x)
    return Variogram(kind, nugget, sill, range_)


def ordinary_kriging(xy, values, query, variogram: Variogram | str = "exponential",
                     return_std: bool = False, drift: str = "constant"):
    """Kriging estimate at ``query`` (M, 2); with ``return_std`` also its standard deviation (M,).

    ``variogram`` is a fitted :class:`Variogram` or the kind to fit (:func:`fit_variogram`).
    ``drift="constant"`` is ordinary kriging: the unknown mean is estimated with the
    weights (Lagrange multiplier), which sum to 1. ``drift="linear"`` is universal
    kriging with a plane ``a + b x + c y`` as the mean (the gradient a fan-and-pad
    greenhouse has from its wet curtain to its fans): the weights reproduce any plane
    exactly, and the variogram is fitted to the residuals from the least-squares plane.
    Coincident sensors are averaged first.
    """
    xy, values, query = _check(xy, values, query)
    xy, values = _merge_coincident(xy, values)
    if drift not in ("constant", "linear"):
        raise PhenoMVSError(f"kriging drift must be constant or linear, got {drift!r}")
    need = 3 if drift == "constant" else 4
    if len(xy) < need:
        raise PhenoMVSError(f"{'universal ' if drift == 'linear' else ''}kriging needs at least {need} sensor "
                            f"places, got {len(xy)} (use idw)")
    centre = xy.mean(axis=0)  # drift terms about the centre: a well-conditioned system

    def drift_terms(p: np.ndarray) -> np.ndarray:
        return np.ones((len(p), 1)) if drift == "constant" else np.column_stack([np.ones(len(p)), p - centre])

    f_sensors, f_query = drift_terms(xy), drift_terms(query)
    if drift == "linear" and np.linalg.matrix_rank(f_sensors) < 3:
        raise PhenoMVSError("universal kriging needs sensors that are not all on one line (use kriging or idw)")
    if isinstance(variogram, str):
        trend = f_sensors @ np.linalg.lstsq(f_sensors, values, rcond=None)[0]
        model = fit_variogram(xy, values - trend if drift == "linear" else values, variogram)
    else:
        model = variogram
    n, p = len(xy), f_sensors.shape[1]
    if model.sill + model.nugget == 0:  # no spatial variation left: the drift alone
        coef = np.linalg.lstsq(f_sensors, values, rcond=None)[0]
        estimate = f_query @ coef
        return (estimate, np.zeros(len(query))) if return_std else estimate
    a = np.zeros((n + p, n + p))
    a[:n, :n] = model(np.linalg.norm(xy[:, None] - xy[None], axis=2))
    a[:n, n:] = f_sensors
    a[n:, :n] = f_sensors.T
    b = np.vstack([model(np.linalg.norm(xy[:, None] - query[None], axis=2)), f_query.T])
    solution = np.linalg.lstsq(a, b, rcond=None)[0]  # lstsq: robust to a near-singular system
    weights = solution[:n]
    estimate = weights.T @ values
    if not return_std:
        return estimate
    variance = np.sum(weights * b[:n], axis=0) + np.sum(solution[n:] * b[n:], axis=0)
    return estimate, np.sqrt(np.clip(variance, 0.0, None))


def _merge_coincident(xy: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keys, inverse = np.unique(np.round(xy, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.bincount(inverse, weights=values, minlength=len(keys))
    return keys, sums / np.bincount(inverse, minlength=len(keys))


# ----------------------------------------------------------------------------- one entry point


def interpolate(xy, values, query, method: str = "idw", power: float = 2.0, neighbours: int | None = None,
                variogram: str = "exponential") -> np.ndarray:
    """Estimate at ``query`` by ``method``: ``idw`` (:func:`idw`), ``kriging`` (ordinary) or ``universal``
    (kriging with a linear drift), see :func:`ordinary_kriging`."""
    if method == "idw":
        return idw(xy, values, query, power=power, neighbours=neighbours)
    if method in ("kriging", "universal"):
        return ordinary_kriging(xy, values, query, variogram=variogram,
                                drift="linear" if method == "universal" else "constant")
    raise PhenoMVSError(f"interpolation method must be one of {', '.join(METHODS)}, got {method!r}")


def leave_one_out(xy, values, method: str = "idw", **options) -> dict:
    """Predict each sensor from all the others: ``{"rmse", "mae", "n"}`` in the values' unit.

    NaN (n 0) with fewer sensors than the method needs (2 for IDW, 4 for kriging, 5 universal).
    """
    xy, values, _ = _check(xy, values, np.zeros((0, 2)))
    need = {"kriging": 4, "universal": 5}.get(method, 2)
    if len(xy) < need:
        return {"rmse": float("nan"), "mae": float("nan"), "n": 0}
    errors = []
    for i in range(len(xy)):
        others = np.arange(len(xy)) != i
        estimate = interpolate(xy[others], values[others], xy[i:i + 1], method=method, **options)[0]
        errors.append(estimate - values[i])
    errors = np.asarray(errors)
    return {"rmse": float(np.sqrt(np.mean(errors**2))), "mae": float(np.mean(np.abs(errors))), "n": int(len(errors))}
