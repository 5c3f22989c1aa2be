"""Growth and yield of plant groups split by an environmental variable, and trait–climate correlations.

- :func:`split_groups`: plants above / below the median of a variable (plants exactly on
  it are left out, so the halves differ), or at or above / below a threshold.
- :func:`mean_curves`: each group's mean series of a trait on the cohort's capture days
  (each plant's series interpolated linearly onto them, never extrapolated), the
  difference high - low and a test per day.
- :func:`group_test`: Welch's t-test (unequal variances) or the Mann–Whitney U test,
  as :mod:`scipy.stats` computes them, two-sided.
- :func:`plant_metrics`: per plant the final value and the mean growth rate
  ``(last - first) / (days between)`` of a trait.
- :func:`correlations`: Pearson's r and Spearman's rho with their p-values of a per-plant
  metric against each environmental variable.
- :func:`compare`: all of it for one trait and variable, JSON-able; yields (fruit count
  and weight per plant) go through :func:`compare_values`; :func:`placed_plants` leaves out
  (and lists) observed plants that have no place in the layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.observations import Observations, days_since

TESTS = ("welch", "mannwhitney")


@dataclass(frozen=True)
class Groups:
    """``high`` and ``low`` plant codes split at ``threshold`` of ``variable``; ``left_out`` on it exactly."""

    variable: str
    threshold: float
    rule: str
    high: list[str]
    low: list[str]
    left_out: list[str]

    def as_dict(self) -> dict:
        return {"variable": self.variable, "threshold": self.threshold, "rule": self.rule, "high": list(self.high),
                "low": list(self.low), "left_out": list(self.left_out)}


def split_groups(values: dict[str, float], variable: str = "", split: str | float = "median") -> Groups:
    """Split plants by ``values`` (``{code: value}``): ``"median"`` or a number (threshold, high = at or above)."""
    if len(values) < 2:
        raise PhenoMVSError(f"splitting needs at least 2 plants, got {len(values)}")
    codes = sorted(values)
    v = np.array([values[c] for c in codes], dtype=np.float64)
    if isinstance(split, str) and split.strip().lower() == "median":
        threshold = float(np.median(v))
        high = [c for c, x in zip(codes, v) if x > threshold]
        low = [c for c, x in zip(codes, v) if x < threshold]
        rule = "median"
    else:
        try:
            threshold = float(split)
        except (TypeError, ValueError):
            raise PhenoMVSError(f"split must be 'median' or a number, got {split!r}") from None
        high = [c for c, x in zip(codes, v) if x >= threshold]
        low = [c for c, x in zip(codes, v) if x < threshold]
        rule = "threshold"
    left_out = [c for c in codes if c not in high and c not in low]
    if not high or not low:
        raise PhenoMVSError(f"the split of {variable or 'the variable'} at {threshold:.4g} leaves a group empty "
                            f"({len(high)} high, {len(low)} low)")
    return Groups(variable, threshold, rule, high, low, left_out)


def group_test(high, low, test: str = "welch") -> dict:
    """Two-sided test of high against low values: ``statistic``, ``p``, means, SDs, counts and ``difference``.

    ``welch``: ``scipy.stats.ttest_ind(equal_var=False)``; ``mannwhitney``:
    ``scipy.stats.mannwhitneyu``. NaN statistic and p with fewer than 2 values a group.
    """
    if test not in TESTS:
        raise PhenoMVSError(f"test must be one of {', '.join(TESTS)}, got {test!r}")
    a = np.asarray(high, dtype=np.float64)
    b = np.asarray(low, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    out = {"test": test, "n_high": int(len(a)), "n_low": int(len(b)),
           "mean_high": float(a.mean()) if len(a) else float("nan"),
           "mean_low": float(b.mean()) if len(b) else float("nan"),
           "sd_high": float(a.std(ddof=1)) if len(a) > 1 else float("nan"),
           "sd_low": float(b.std(ddof=1)) if len(b) > 1 else float("nan")}
    out["difference"] = out["mean_high"] - out["mean_low"]
    if len(a) < 2 or len(b) < 2:
        out.update(statistic=float("nan"), p=float("nan"))
        return out
    if test == "welch":
        if np.ptp(np.concatenate([a, b])) == 0 or (np.ptp(a) == 0 and np.ptp(b) == 0):
            out.update(statistic=float("nan"), p=float("nan"))
            return out
        result = stats.ttest_ind(a, b, equal_var=False)
    else:
        result = stats.mannwhitneyu(a, b, alternative="two-sided")
    out.update(statistic=float(result.statistic), p=float(result.pvalue))
    return out


def capture_days(obs: Observations, trait: str, origin: float) -> np.ndarray:
    """The cohort's capture days of ``trait`` (days since ``origin``, rounded to whole days, sorted, unique)."""
    t = obs.time[(obs.trait == trait) & np.isfinite(obs.time)]
    return np.unique(np.round(days_since(t, origin)))


def plant_curve(obs: Observations, plant: str, trait: str, days: np.ndarray, origin: float) -> np.ndarray:
    """One plant's trait on ``days`` (linear between its captures, NaN outside them)."""
    t, v = obs.series(plant, trait)
    if len(v) == 0:
        return np.full(len(days), np.nan)
    d = days_since(t, origin)
    # Snap captures to whole days as capture_days does, so a plant captured on the grid day is exact there.
    d = np.round(d)
    out = np.interp(days, d, v)
    out[(days < d.min()) | (days > d.max())] = np.nan
    return out


def mean_curves(obs: Observations, trait: str, groups: Groups, origin: float | None = None,
                test: str = "welch") -> dict:
    """Mean, SD and n of each group per capture day, the difference high - low and a test per day."""
    origin = float(np.nanmin(obs.time)) if origin is None else origin
    days = capture_days(obs, trait, origin)
    out = {"trait": trait, "days": days.tolist()}
    curves = {}
    for name, codes in (("high", groups.high), ("low", groups.low)):
        rows = np.array([plant_curve(obs, c, trait, days, origin) for c in codes]).reshape(len(codes), len(days))
        curves[name] = rows
        n = np.sum(np.isfinite(rows), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"), _quiet():
            mean = np.nanmean(rows, axis=0)
            sd = np.nanstd(rows, axis=0, ddof=1)
        out[name] = {"mean": mean.tolist(), "sd": np.where(n > 1, sd, np.nan).tolist(), "n": n.tolist()}
    out["difference"] = (np.array(out["high"]["mean"]) - np.array(out["low"]["mean"])).tolist()
    out["tests"] = [group_test(curves["high"][:, i], curves["low"][:, i], test) for i in range(len(days))]
    return out


def plant_metrics(obs: Observations, trait: str) -> dict[str, dict[str, float]]:
    """``{plant: {"final": last value, "rate": (last - first) / days between}}`` (rate NaN with one capture)."""
    out = {}
    for plant in obs.plants():
        t, v = obs.series(plant, trait)
        if len(v) == 0:
            continue
        span = (t[-1] - t[0]) / 86400.0 if len(t) > 1 else 0.0
        out[plant] = {"final": float(v[-1]), "rate": float((v[-1] - v[0]) / span) if span > 0 else float("nan")}
    return out


def correlations(metric: dict[str, float], environment: dict[str, dict[str, float]],
                 variables: list[str] | None = None) -> dict[str, dict]:
    """Pearson and Spearman correlation (with two-sided p) of ``metric`` (``{plant: value}``) with each variable.

    Plants missing either value are left out; fewer than 3 pairs give NaN.
    """
    plants = [p for p in sorted(metric) if p in environment and np.isfinite(metric[p])]
    if variables is None:
        variables = sorted({v for p in plants for v in environment[p]})
    out = {}
    for var in variables:
        pairs = [(metric[p], environment[p][var]) for p in plants if var in environment[p]]
        entry = {"n": len(pairs), "pearson_r": float("nan"), "pearson_p": float("nan"),
                 "spearman_rho": float("nan"), "spearman_p": float("nan")}
        if len(pairs) >= 3:
            m, e = np.array(pairs).T
            if np.ptp(m) > 0 and np.ptp(e) > 0:
                pr = stats.pearsonr(m, e)
                sr = stats.spearmanr(m, e)
                entry.update(pearson_r=float(pr.statistic), pearson_p=float(pr.pvalue),
                             spearman_rho=float(sr.statistic), spearman_p=float(sr.pvalue))
        out[var] = entry
    return out


def compare_values(values: dict[str, float], groups: Groups, test: str = "welch") -> dict:
    """Test per-plant ``values`` (a final trait value, a rate, a yield) of the high against the low group."""
    return group_test([values[c] for c in groups.high if c in values],
                       [values[c] for c in groups.low if c in values], test)


def placed_plants(obs: Observations, codes, plants=None) -> tuple[Observations, list[dict]]:
    """``(observations of the plants to compare, skipped)``: a comparison by environment needs a place.

    ``codes`` are the layout's plant codes; ``plants`` (codes, optional) narrows the cohort
    first, each one must have observations. A plant that is not a code of the layout (a
    "control" plant, a name) has no place on the map and so no environment value: it is
    left out and listed in ``skipped`` as ``{"plant", "reason"}``, not a reason to refuse
    the whole comparison.
    """
    observed = obs.plants()
    if plants is not None:
        wanted = list(dict.fromkeys(str(p).strip() for p in plants if str(p).strip()))
        absent = [p for p in wanted if p not in set(observed)]
        if not wanted or absent:
            raise PhenoMVSError(f"plant(s) {', '.join(absent[:5]) or '(none given)'} have no observations to compare"
                                f"; observed: {', '.join(observed[:10])}{' ...' if len(observed) > 10 else ''}")
        observed = [p for p in observed if p in set(wanted)]
    known = set(codes)
    skipped = [{"plant": p, "reason": "not a row-column code of the layout, so it has no place on the map"}
               for p in observed if p not in known]
    kept = [p for p in observed if p in known]
    if not kept:
        raise PhenoMVSError(f"none of the plants {', '.join(observed[:5])} is a row-column code of the layout")
    return obs.subset(plants=kept), skipped


def compare(obs: Observations, environment: dict[str, dict[str, float]], variable: str, trait: str,
            split: str | float = "median", test: str = "welch", yields: Observations | None = None) -> dict:
    """The group comparison of one trait by one variable, JSON-able.

    ``environment`` is ``{plant: {variable: value}}`` (e.g. from
    :func:`phenomvs.growth.maps.plant_environment`); only plants with observations are
    split. The result holds the groups, the mean curves, tests of the final value and of
    the mean rate, the correlations of final value and rate with every variable, and,
    with ``yields``, the tests and correlations of fruit count and weight.
    """
    if trait not in set(obs.trait.tolist()):
        raise PhenoMVSError(f"no observations of {trait}; there are {', '.join(obs.traits()) or 'none'}")
    plants = [p for p in obs.plants() if p in environment and variable in environment[p]]
    missing = [p for p in obs.plants() if p not in plants]
    if missing:
        raise PhenoMVSError(f"no {variable} value for plant(s) {', '.join(missing[:5])}: are they in the layout?")
    groups = split_groups({p: environment[p][variable] for p in plants}, variable, split)
    metrics = plant_metrics(obs, trait)
    final = {p: m["final"] for p, m in metrics.items()}
    rate = {p: m["rate"] for p, m in metrics.items()}
    out = {
        "variable": variable, "trait": trait, "groups": groups.as_dict(),
        "environment": {p: environment[p] for p in plants},
        "curves": mean_curves(obs, trait, groups, test=test),
        "final": compare_values(final, groups, test), "rate": compare_values(rate, groups, test),
        "plants": metrics,
        "correlations": {"final": correlations(final, environment), "rate": correlations(rate, environment)},
    }
    if yields is not None:
        out["yield"] = {}
        for key in ("fruit_count", "fruit_weight"):
            per_plant = yields.total(key)  # every harvest of the plant
            if per_plant:
                out["yield"][key] = {"per_plant": per_plant, "test": compare_values(per_plant, groups, test),
                                     "correlations": correlations(per_plant, environment)}
    return out


class _quiet:
    """Silence numpy's 'mean of empty slice' warnings: an empty column is NaN, which is what we want."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
