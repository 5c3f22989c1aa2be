"""Validation: computed traits against manual measurements, computed clouds against reference scans.

Manual measurements (``plant``, date, ``trait``, ``value``, ``unit``: the observation format
of :mod:`phenomvs.growth.observations`) are matched to computed observations of the same
plant and trait nearest in time, within a tolerance (one day by default: a plant measured
by hand the day after its capture). Per trait the paper's statistics (R², MAPE; with MAE
and RMSE, :func:`phenomvs.evaluate.trait_stats`) and the Bland–Altman agreement:
``bias = mean(computed - measured)``, limits of agreement ``bias ± 1.96 SD`` (sample SD).

A reference cloud (LiDAR, structured light) is compared with a capture's cloud after
registering the capture onto it (:func:`phenomvs.cloud.register.register_clouds`, or a
given transform): Hausdorff distance as TRAITS.md defines it, Chamfer distance and the
F-score at 5 and 10 mm (:func:`phenomvs.evaluate.cloud_distances`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.evaluate import cloud_distances, trait_stats
from phenomvs.growth.figures import png_bytes
from phenomvs.growth.observations import OBSERVABLE, Observations
from phenomvs.growth.tables import iso_time

#: F-score thresholds (m) of the cloud comparison.
CLOUD_THRESHOLDS = (0.005, 0.010)


def match_measurements(manual: Observations, computed: Observations, tolerance_days: float = 1.0) -> dict:
    """Pair each manual measurement with the computed value of its plant and trait nearest in time.

    Within ``tolerance_days`` calendar days (UTC dates, so a measurement dated the day
    after a capture is 1 day off at any hour); each computed value pairs at most once
    (closest in time first). Returns ``{"pairs": [{plant, trait, measured_at, captured_at, measured,
    computed}], "unmatched": [{plant, trait, measured_at, reason}]}``.
    """
    if tolerance_days < 0:
        raise PhenoMVSError(f"tolerance must be >= 0 days, got {tolerance_days}")
    candidates = []  # (|dt|, manual index, computed index)
    for i in range(len(manual)):
        same = np.flatnonzero((computed.plant == manual.plant[i]) & (computed.trait == manual.trait[i]))
        if len(same) == 0:
            continue
        if np.isnan(manual.time[i]):
            dt = days = np.zeros(len(same))
        else:
            dt = np.abs(computed.time[same] - manual.time[i]) / 86400.0
            # Calendar days (UTC) apart: a hand measurement dated the next day is 1 day off, whatever the hour.
            days = np.abs(np.floor(computed.time[same] / 86400.0) - np.floor(manual.time[i] / 86400.0))
        for j, d, whole in zip(same, dt, days):
            if whole <= tolerance_days:
                candidates.append((float(d), i, int(j)))
    candidates.sort()
    used_m, used_c, pairs = set(), set(), {}
    for _d, i, j in candidates:
        if i in used_m or j in used_c:
            continue
        used_m.add(i)
        used_c.add(j)
        pairs[i] = j
    out_pairs, unmatched = [], []
    for i in range(len(manual)):
        entry = {"plant": manual.plant[i], "trait": manual.trait[i],
                 "measured_at": None if np.isnan(manual.time[i]) else iso_time(manual.time[i])}
        if i in pairs:
            j = pairs[i]
            out_pairs.append({**entry, "captured_at": None if np.isnan(computed.time[j]) else iso_time(computed.time[j]),
                              "measured": float(manual.value[i]), "computed": float(computed.value[j])})
        else:
            has_any = np.any((computed.plant == manual.plant[i]) & (computed.trait == manual.trait[i]))
            unmatched.append({**entry, "reason": f"no capture within {tolerance_days:g} days" if has_any
                              else "no computed value of this plant and trait"})
    return {"pairs": out_pairs, "unmatched": unmatched}


def bland_altman(measured, computed) -> dict:
    """Bland–Altman agreement of ``computed`` with ``measured`` (N,): bias, SD and 95 % limits (unit).

    NaN SD and limits with fewer than 2 pairs.
    """
    m = np.asarray(measured, dtype=np.float64).reshape(-1)
    c = np.asarray(computed, dtype=np.float64).reshape(-1)
    if m.shape != c.shape:
        raise ValueError("measured and computed need the same length")
    d = c - m
    if len(d) == 0:
        nan = float("nan")
        return {"bias": nan, "sd": nan, "loa_low": nan, "loa_high": nan, "n": 0}
    bias = float(d.mean())
    sd = float(d.std(ddof=1)) if len(d) > 1 else float("nan")
    return {"bias": bias, "sd": sd, "loa_low": bias - 1.96 * sd, "loa_high": bias + 1.96 * sd, "n": int(len(d))}


def validation_report(manual: Observations, computed: Observations, tolerance_days: float = 1.0) -> dict:
    """Matched pairs and, per trait, ``{r2, mape, mae, rmse, n, n_dropped, unit, bland_altman}``."""
    matched = match_measurements(manual, computed, tolerance_days)
    traits = {}
    for trait in OBSERVABLE:
        pairs = [p for p in matched["pairs"] if p["trait"] == trait]
        if not pairs:
            continue
        m = np.array([p["measured"] for p in pairs])
        c = np.array([p["computed"] for p in pairs])
        traits[trait] = {**trait_stats(m, c).as_dict(), "unit": OBSERVABLE[trait], "bland_altman": bland_altman(m, c)}
    if not traits:
        raise PhenoMVSError("no manual measurement matches a computed value (same plant and trait, "
                            f"within {tolerance_days:g} days)")
    return {"traits": traits, "tolerance_days": tolerance_days, **matched}


def scatter_png(report: dict, path: str | Path | None = None) -> bytes:
    """PNG: per trait, computed against measured with the 1:1 line, R² and MAPE in the title."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    traits = list(report["traits"])
    cols = min(3, len(traits))
    rows = (len(traits) + cols - 1) // cols
    figure, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.8 * rows), squeeze=False)
    for axis, trait in zip(axes.ravel(), traits):
        pairs = [p for p in report["pairs"] if p["trait"] == trait]
        m = np.array([p["measured"] for p in pairs])
        c = np.array([p["computed"] for p in pairs])
        low, high = float(min(m.min(), c.min())), float(max(m.max(), c.max()))
        pad = 0.05 * (high - low or abs(high) or 1.0)
        axis.plot([low - pad, high + pad], [low - pad, high + pad], "--", color="#757575", linewidth=1, label="1:1")
        axis.scatter(m, c, s=18, color="#1e88e5", edgecolors="white", linewidths=0.4)
        s = report["traits"][trait]
        unit = s["unit"]
        axis.set_title(f"{trait}\nR² {s['r2']:.3f}, MAPE {s['mape']:.2f} %, n {s['n']}", fontsize=9)
        axis.set_xlabel(f"measured ({unit})")
        axis.set_ylabel(f"computed ({unit})")
        axis.set_xlim(low - pad, high + pad)
        axis.set_ylim(low - pad, high + pad)
        axis.set_aspect("equal")
        axis.legend(fontsize=7, loc="upper left")
    for axis in axes.ravel()[len(traits):]:
        axis.axis("off")
    return png_bytes(figure, path, dpi=100)


def validate_cloud(reference, cloud, transform: np.ndarray | None = None, pairs: np.ndarray | None = None,
                   voxel: float | None = None, thresholds: tuple[float, ...] = CLOUD_THRESHOLDS) -> dict:
    """Compare a capture's ``cloud`` with a ``reference`` scan (both metres; PointCloud or (N, 3)).

    The capture is first moved onto the reference: by ``transform`` (4, 4) when given,
    else by :func:`phenomvs.cloud.register.register_clouds` (``pairs`` and ``voxel`` as
    there; a failed registration raises its error). Returns ``{"hausdorff", "chamfer"}``
    (m), ``"f_score"``/``"precision"``/``"recall"`` keyed by threshold in mm
    (``"5mm"``, ``"10mm"``), the points of each cloud and the registration summary.
    """
    ref = _points(reference, "reference")
    cap = _points(cloud, "cloud")
    if transform is not None:
        t = np.asarray(transform, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise PhenoMVSError("transform must be a finite 4 x 4 matrix")
        registration = {"method": "given", "transform": t.tolist()}
    else:
        from phenomvs.cloud.register import register_clouds  # open3d only when registering

        found = register_clouds(cap, ref, voxel=voxel, pairs=pairs)
        t = found.transform
        registration = found.as_dict()
    moved = cap @ t[:3, :3].T + t[:3, 3]
    out: dict = {"points_reference": int(len(ref)), "points_cloud": int(len(cap)), "registration": registration,
                 "f_score": {}, "precision": {}, "recall": {}}
    for threshold in thresholds:
        d = cloud_distances(moved, ref, threshold=threshold)
        key = f"{threshold * 1000:g}mm"
        out["hausdorff"], out["chamfer"] = d.hausdorff, d.chamfer
        out["f_score"][key], out["precision"][key], out["recall"][key] = d.f_score, d.precision, d.recall
    return out


def _points(cloud, what: str) -> np.ndarray:
    points = getattr(cloud, "points", cloud)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PhenoMVSError(f"{what} must be a point cloud of (N, 3) points")
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        raise PhenoMVSError(f"{what} has no finite points")
    return points
