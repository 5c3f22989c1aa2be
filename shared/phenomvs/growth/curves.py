"""Growth over time: rates between captures, and logistic / Gompertz curves fitted to a series.

Time ``t`` is in days (since a chosen origin, e.g. the first capture); values in the
trait's SI unit. The two sigmoid models, both with asymptote ``K``, rate ``r`` (1/day)
and inflection time ``t0`` (days):

- logistic: ``y = K / (1 + exp(-r (t - t0)))``, inflection at ``K / 2``;
- Gompertz: ``y = K exp(-exp(-r (t - t0)))``, inflection at ``K / e`` (growth that
  slows earlier than it starts).

:func:`fit_curve` fits one by least squares (``scipy.optimize.curve_fit``) and gives
standard errors (square roots of the covariance's diagonal, scaled by the residual
variance), R² (``1 - SS_res / SS_tot``) and AICc; :func:`fit_growth` fits both and
chooses the one with the lower AICc. With fewer than :data:`MIN_POINTS` captures (three
parameters, and AICc needs n > k + 1) a fit is refused with the reason.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import OptimizeWarning, curve_fit

MODELS = ("logistic", "gompertz")
#: Fewest captures (at distinct times) a three-parameter fit accepts.
MIN_POINTS = 5


def logistic(t, K, r, t0):
    """Logistic curve at days ``t``."""
    return K / (1.0 + np.exp(-r * (np.asarray(t, dtype=np.float64) - t0)))


def gompertz(t, K, r, t0):
    """Gompertz curve at days ``t``."""
    return K * np.exp(-np.exp(-r * (np.asarray(t, dtype=np.float64) - t0)))


CURVES = {"logistic": logistic, "gompertz": gompertz}


@dataclass(frozen=True)
class CurveFit:
    """One fitted model, or a refusal (``ok`` False, ``reason`` says why, numbers NaN).

    ``params`` and ``errors`` map ``K`` (unit), ``r`` (1/day), ``t0`` (day) to values and
    standard errors; ``r2`` (1), ``rmse`` (unit), ``aicc`` over ``n`` points.
    """

    model: str
    ok: bool
    params: dict[str, float] = field(default_factory=dict)
    errors: dict[str, float] = field(default_factory=dict)
    r2: float = float("nan")
    rmse: float = float("nan")
    aicc: float = float("nan")
    n: int = 0
    reason: str = ""

    def predict(self, t) -> np.ndarray:
        if not self.ok:
            raise ValueError(f"no {self.model} curve: {self.reason}")
        return CURVES[self.model](t, self.params["K"], self.params["r"], self.params["t0"])

    def as_dict(self) -> dict:
        return {"model": self.model, "ok": self.ok, "params": dict(self.params), "errors": dict(self.errors),
                "r2": self.r2, "rmse": self.rmse, "aicc": self.aicc, "n": self.n, "reason": self.reason}


@dataclass(frozen=True)
class GrowthFit:
    """Both models fitted to one series; ``best`` the one with the lower AICc (None if both refused)."""

    fits: dict[str, CurveFit]
    best: str | None
    reason: str = ""

    @property
    def chosen(self) -> CurveFit | None:
        return self.fits[self.best] if self.best else None

    def as_dict(self) -> dict:
        return {"best": self.best, "reason": self.reason, "fits": {k: f.as_dict() for k, f in self.fits.items()}}


def growth_rates(t, y) -> dict[str, list[float]]:
    """Rates between consecutive captures of a series sorted by time.

    ``t`` (K,) days, ``y`` (K,) values. Returns lists of K - 1: ``interval_start``/
    ``interval_end`` (days), ``absolute`` (unit/day) ``(y2 - y1) / (t2 - t1)`` and
    ``relative`` (1/day) ``(ln y2 - ln y1) / (t2 - t1)`` (NaN where a value is <= 0).
    Captures at the same time give no interval.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    dt = np.diff(t)
    keep = dt > 0
    start, end = t[:-1][keep], t[1:][keep]
    dy = np.diff(y)[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.where(y > 0, np.log(np.where(y > 0, y, 1.0)), np.nan)
        relative = np.diff(logs)[keep] / dt[keep]
    return {"interval_start": start.tolist(), "interval_end": end.tolist(),
            "absolute": (dy / dt[keep]).tolist(), "relative": relative.tolist()}


def fit_curve(t, y, model: str = "logistic") -> CurveFit:
    """Fit ``model`` to days ``t`` (K,) and values ``y`` (K,); a refusal (``ok`` False) says why."""
    if model not in CURVES:
        raise ValueError(f"growth model must be one of {', '.join(MODELS)}, got {model!r}")
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    keep = np.isfinite(t) & np.isfinite(y)
    t, y = t[keep], y[keep]
    n = len(t)
    distinct = len(np.unique(t))
    if distinct < MIN_POINTS:
        return CurveFit(model, False, n=n, reason=f"needs at least {MIN_POINTS} captures at distinct times, "
                                                  f"got {distinct}")
    if np.ptp(y) == 0:
        return CurveFit(model, False, n=n, reason="the values do not change: no growth to fit")
    if np.any(y <= 0) or np.polyfit(t, y, 1)[0] <= 0:
        return CurveFit(model, False, n=n, reason="a growth curve needs positive values that increase over time")
    span = float(np.ptp(t))
    best = None
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    # Several starting points, the usual one first: sigmoid fits have local minima when the
    # plateau is not reached yet. Stop at the first that explains 99.9 % of the variance.
    starts = [(k, f) for k in (1.05, 1.5, 3.0) for f in (0.6, 0.3, 1.0)]
    for k_factor, t0_frac in starts:
        if best is not None and best[0] <= 1e-3 * ss_tot:
            break
        K0 = k_factor * float(y.max())
        t00 = float(t.min()) + t0_frac * span
        r0 = 4.0 / span if model == "logistic" else 2.0 / span
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", OptimizeWarning)
                popt, pcov = curve_fit(CURVES[model], t, y, p0=[K0, r0, t00], maxfev=4000,
                                       bounds=([0.5 * y.max(), 1e-6, t.min() - 10 * span],
                                               [100 * y.max(), 50.0 / max(np.min(np.diff(np.unique(t))), 1e-9),
                                                t.max() + 10 * span]))
        except (RuntimeError, ValueError):
            continue
        ss = float(np.sum((y - CURVES[model](t, *popt)) ** 2))
        if best is None or ss < best[0]:
            best = (ss, popt, pcov)
    if best is None:
        return CurveFit(model, False, n=n, reason="the least-squares fit did not converge")
    ss_res, popt, pcov = best
    k = 3
    errors = np.sqrt(np.clip(np.diag(pcov), 0.0, None)) if np.all(np.isfinite(pcov)) else np.full(3, np.nan)
    aicc = n * math.log(max(ss_res, 1e-300) / n) + 2 * k + 2 * k * (k + 1) / (n - k - 1) if n > k + 1 \
        else float("nan")
    names = ("K", "r", "t0")
    return CurveFit(model, True, params={a: float(b) for a, b in zip(names, popt)},
                    errors={a: float(b) for a, b in zip(names, errors)},
                    r2=1.0 - ss_res / ss_tot, rmse=math.sqrt(ss_res / n), aicc=float(aicc), n=n)


def fit_growth(t, y, models: tuple[str, ...] = MODELS) -> GrowthFit:
    """Fit every model of ``models``; the best is the lowest AICc among those that fitted."""
    fits = {m: fit_curve(t, y, m) for m in models}
    good = [f for f in fits.values() if f.ok]
    if not good:
        return GrowthFit(fits, None, reason=next(iter(fits.values())).reason)
    return GrowthFit(fits, min(good, key=lambda f: f.aicc).model)


# ----------------------------------------------------------------------------- a cohort of plants


def cohort_series(obs, trait: str) -> dict:
    """Every plant's series of ``trait`` in :class:`~phenomvs.growth.observations.Observations` ``obs``, JSON-able.

    ``{"trait", "origin" (ISO time of the cohort's first capture), "plants": {code: {"captured_at",
    "days", "values", "rates"}}}``; days count from the origin, rates as :func:`growth_rates`.
    """
    from phenomvs.growth.observations import days_since
    from phenomvs.growth.tables import iso_time

    origin = float(np.nanmin(obs.time))
    plants = {}
    for plant in obs.plants():
        t, v = obs.series(plant, trait)
        if len(v):
            d = days_since(t, origin)
            plants[plant] = {"captured_at": [iso_time(x) for x in t], "days": d.tolist(), "values": v.tolist(),
                             "rates": growth_rates(d, v)}
    return {"trait": trait, "origin": iso_time(origin), "plants": plants}


def fit_cohort(obs, trait: str, model: str = "auto") -> dict[str, GrowthFit]:
    """``{plant: GrowthFit}`` of ``trait`` on days since the cohort's first capture.

    ``model``: ``auto`` (both models, the lower AICc chosen), ``logistic`` or ``gompertz``.
    """
    from phenomvs.growth.observations import days_since

    if model != "auto" and model not in CURVES:
        raise ValueError(f"growth model must be auto or one of {', '.join(MODELS)}, got {model!r}")
    origin = float(np.nanmin(obs.time))
    models = MODELS if model == "auto" else (model,)
    fits = {}
    for plant in obs.plants():
        t, v = obs.series(plant, trait)
        if len(v):
            fits[plant] = fit_growth(days_since(t, origin), v, models)
    return fits
