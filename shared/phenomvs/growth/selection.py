"""Choose k plants that span the environmental range (the paper followed 8 such plants).

Each plant is a point in the space of its environmental variables, standardised (z-score
over all plants, so that lux and °C weigh alike). The selection is greedy maximin
(farthest-point sampling): the first plant is the one farthest from the mean conditions
(the most extreme), each next one the plant whose nearest already-chosen plant is
farthest. That spreads the k plants over the extremes and the middle of the range, and
every choice has a reason: where the plant's conditions lie, and how far it is from the
plants already chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenomvs.errors import PhenoMVSError


@dataclass(frozen=True)
class Choice:
    """One chosen plant: its ``values`` and ``z`` scores per variable, ``distance`` (in SD)
    from the nearest plant chosen before it (from the mean for the first), and ``reason``."""

    rank: int
    code: str
    values: dict[str, float]
    z: dict[str, float]
    distance: float
    nearest: str | None
    reason: str

    def as_dict(self) -> dict:
        return {"rank": self.rank, "code": self.code, "values": dict(self.values), "z": dict(self.z),
                "distance_sd": self.distance, "nearest_chosen": self.nearest, "reason": self.reason}


def select_plants(plant_values: dict[str, dict[str, float]], k: int, variables: list[str] | None = None,
                  units: dict[str, str] | None = None, weights: dict[str, float] | None = None,
                  exclude: list[str] | None = None, decorrelate: bool = False) -> list[Choice]:
    """Pick ``k`` plants of ``plant_values`` (``{code: {variable: value}}``) by greedy maximin.

    ``variables`` default to every variable all plants have; ``weights`` scale a
    variable's standardised axis (default 1); ``exclude`` are codes not to choose
    (dead or border plants). ``decorrelate`` measures distances in whitened principal
    components (Mahalanobis distance) instead, so that two variables driven by one cause
    (temperature and humidity both set by the distance from a wet curtain) count once;
    components with under 1 % of the largest one's variance are dropped (:func:`whiten`). Ties break by plant code, so the choice
    is reproducible.
    """
    if k < 1:
        raise PhenoMVSError(f"choose at least one plant, got k={k}")
    exclude = set(exclude or [])
    codes = sorted((c for c in plant_values if c not in exclude), key=_code_key)
    if len(codes) < k:
        raise PhenoMVSError(f"cannot choose {k} plants from {len(codes)}")
    if variables is None:
        variables = sorted(set.intersection(*(set(plant_values[c]) for c in codes)))
    if not variables:
        raise PhenoMVSError("no environmental variable common to all plants")
    missing = [(c, v) for c in codes for v in variables if v not in plant_values[c]]
    if missing:
        raise PhenoMVSError(f"plant {missing[0][0]} has no value of {missing[0][1]}")
    values = np.array([[float(plant_values[c][v]) for v in variables] for c in codes])
    mean, sd = values.mean(axis=0), values.std(axis=0)
    z = np.where(sd > 0, (values - mean) / np.where(sd > 0, sd, 1.0), 0.0)
    w = np.array([float((weights or {}).get(v, 1.0)) for v in variables])
    zw = z * w
    if decorrelate:
        zw = whiten(zw)
    chosen: list[int] = []
    nearest_dist = np.linalg.norm(zw, axis=1)  # distance to the mean before anything is chosen
    nearest_of = np.full(len(codes), -1)
    choices: list[Choice] = []
    units = units or {}
    for rank in range(1, k + 1):
        candidates = np.setdiff1d(np.arange(len(codes)), chosen)
        best = candidates[np.argmax(nearest_dist[candidates])]  # argmax takes the first: lowest code on ties
        reason = _reason(variables, values[best], z[best], units, rank, nearest_dist[best],
                         None if nearest_of[best] < 0 else codes[nearest_of[best]], values.min(0), values.max(0))
        choices.append(Choice(rank=rank, code=codes[best],
                              values={v: float(x) for v, x in zip(variables, values[best])},
                              z={v: float(x) for v, x in zip(variables, z[best])},
                              distance=float(nearest_dist[best]),
                              nearest=None if nearest_of[best] < 0 else codes[nearest_of[best]], reason=reason))
        chosen.append(int(best))
        d = np.linalg.norm(zw - zw[best], axis=1)
        if rank == 1:
            nearest_dist, nearest_of = d, np.full(len(codes), best)
        else:
            closer = d < nearest_dist
            nearest_dist = np.where(closer, d, nearest_dist)
            nearest_of = np.where(closer, best, nearest_of)
    return choices


def whiten(z: np.ndarray, min_fraction: float = 0.01) -> np.ndarray:
    """(N, V) centred scores -> (N, C) whitened principal components (unit variance, uncorrelated).

    Components whose variance is below ``min_fraction`` of the largest are dropped: a
    variable that is (nearly) a linear function of others adds no direction, only its
    interpolation noise, which whitening would blow up to unit variance and then select
    on. Euclidean distance between rows is then the Mahalanobis distance of the scores
    in the kept components.
    """
    z = np.asarray(z, dtype=np.float64)
    centred = z - z.mean(axis=0)
    covariance = centred.T @ centred / max(len(z), 1)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    keep = eigenvalues > min_fraction * max(float(eigenvalues.max()), 1e-300)
    return centred @ eigenvectors[:, keep] / np.sqrt(eigenvalues[keep])


def coverage(plant_values: dict[str, dict[str, float]], chosen: list[str], variables: list[str]) -> dict[str, float]:
    """Fraction (0..1) of each variable's range over all plants that the chosen plants span."""
    out = {}
    for v in variables:
        every = np.array([plant_values[c][v] for c in plant_values])
        picked = np.array([plant_values[c][v] for c in chosen])
        span = float(every.max() - every.min())
        out[v] = 1.0 if span == 0 else float((picked.max() - picked.min()) / span)
    return out


def _reason(variables, values, z, units, rank, distance, nearest, low, high) -> str:
    parts = []
    for v, x, s, lo, hi in zip(variables, values, z, low, high):
        level = "highest" if x == hi else "lowest" if x == lo else "high" if s >= 0.5 else "low" if s <= -0.5 \
            else "middle"
        shown = f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}"
        parts.append(f"{level} {v} {shown} {units.get(v, '')}".rstrip() + f" ({s:+.1f} SD)")
    where = "; ".join(parts)
    if rank == 1:
        return f"most extreme conditions, {distance:.2f} SD from the mean: {where}"
    return f"{distance:.2f} SD from the nearest plant chosen before ({nearest}): {where}"


def _code_key(code: str):
    try:
        row, column = (int(p) for p in str(code).split("-"))
        return (0, row, column, "")
    except ValueError:
        return (1, 0, 0, str(code))
