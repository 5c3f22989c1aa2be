"""Maps of an environmental variable over the greenhouse for a time window: a JSON grid and a PNG.

:func:`environment_map` reduces the readings of the window to one value per sensor,
interpolates them (:mod:`phenomvs.growth.interpolate`) on a regular grid over the layout
and at every plant, and scores the map by leave-one-out at the sensors.
:func:`map_png` draws it: heat map, sensors with their values, plants, landmarks and a
colour bar with the unit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.figures import png_bytes
from phenomvs.growth.interpolate import interpolate, leave_one_out
from phenomvs.growth.layout import Layout
from phenomvs.growth.readings import Readings, SensorValues
from phenomvs.growth.tables import iso_time

#: At most this many grid cells on the longer side (a finer ``resolution`` is coarsened to it), so a
#: map holds at most 250 x 250 cells however fine the step asked: its JSON stays about a megabyte.
MAX_CELLS = 250


@dataclass(frozen=True, eq=False)
class EnvironmentMap:
    """A variable on a grid: ``grid[i, j]`` is at ``(x[j], y[i])``; shapes (ny, nx), (nx,), (ny,).

    ``plants`` maps each plant code to its interpolated value; ``sensors`` are the
    values interpolated from; ``loo`` the leave-one-out ``rmse``/``mae`` (unit) and ``n``.
    """

    variable: str
    unit: str
    method: str
    options: dict
    x: np.ndarray
    y: np.ndarray
    grid: np.ndarray
    plants: dict[str, float]
    sensors: SensorValues
    loo: dict
    resolution: float = float("nan")  #: the grid step used, m (coarser than asked past MAX_CELLS)

    def as_dict(self) -> dict:
        """JSON-able: the grid as nested lists (rows = y), plants, sensors, window and scores."""
        return {
            "variable": self.variable, "unit": self.unit, "method": self.method, "options": dict(self.options),
            "window": {"start": iso_time(self.sensors.start), "end": iso_time(self.sensors.end),
                       "statistic": self.sensors.statistic},
            "resolution": self.resolution,
            "x": self.x.tolist(), "y": self.y.tolist(), "grid": self.grid.tolist(),
            "range": {"min": float(self.grid.min()), "max": float(self.grid.max())},
            "plants": dict(self.plants),
            "sensors": self.sensors.as_dict()["sensors"],
            "leave_one_out": dict(self.loo),
        }


def environment_map(readings: Readings, layout: Layout, variable: str, start: float | None = None,
                    end: float | None = None, method: str = "idw", resolution: float | None = None,
                    statistic: str = "mean", power: float = 2.0, neighbours: int | None = None,
                    variogram: str = "exponential") -> EnvironmentMap:
    """Interpolate ``variable`` over the layout for the window ``start``..``end`` (s UTC, None: open).

    ``resolution`` is the grid step in metres (default a quarter of the smaller
    spacing; coarsened so that the longer side has at most :data:`MAX_CELLS` cells, the
    step used is ``EnvironmentMap.resolution``); ``statistic`` reduces each sensor's
    readings in the window; ``power`` and ``neighbours`` are IDW's, ``variogram`` kriging's.
    """
    sensors = readings.sensor_values(variable, start, end, statistic)
    xmin, xmax, ymin, ymax = layout.extent()
    step = 0.25 * min(layout.row_spacing, layout.plant_spacing) if resolution is None else float(resolution)
    if not step > 0:
        raise PhenoMVSError(f"map resolution must be a positive number of metres, got {resolution}")
    step = max(step, max(xmax - xmin, ymax - ymin) / MAX_CELLS)
    x = np.arange(xmin, xmax + 0.5 * step, step)
    y = np.arange(ymin, ymax + 0.5 * step, step)
    gx, gy = np.meshgrid(x, y)
    options = {"power": power, "neighbours": neighbours} if method == "idw" else {"variogram": variogram}
    query = np.column_stack([gx.ravel(), gy.ravel()])
    codes = layout.codes()
    at = np.vstack([query, layout.positions(codes)])
    values = interpolate(sensors.xy, sensors.values, at, method=method, **options)
    grid = values[: len(query)].reshape(gy.shape)
    plants = {code: float(v) for code, v in zip(codes, values[len(query):])}
    loo = leave_one_out(sensors.xy, sensors.values, method=method, **options)
    return EnvironmentMap(variable=variable, unit=sensors.unit, method=method, options=options, x=x, y=y,
                          grid=grid, plants=plants, sensors=sensors, loo=loo, resolution=float(step))


def plant_environment(maps: list[EnvironmentMap]) -> dict[str, dict[str, float]]:
    """``{plant code: {variable: value}}`` from maps of the same layout."""
    out: dict[str, dict[str, float]] = {}
    for m in maps:
        for code, v in m.plants.items():
            out.setdefault(code, {})[m.variable] = v
    return out


def format_number(value: float) -> str:
    """A reading for a label: whole numbers from 1000 up (11314, not 1.13e+04), 3 significant digits below."""
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"


_LANDMARK_STYLE = {"vent": ("^", "#1565c0"), "fan": ("s", "#6a1b9a"), "wet_curtain": ("|", "#00838f"),
                   "reservoir": ("D", "#0277bd")}


def map_png(env: EnvironmentMap, layout: Layout, path: str | Path | None = None,
            highlight: list[str] | None = None, title: str | None = None) -> bytes:
    """Draw the map as a PNG; write it to ``path`` when given, and return its bytes.

    ``highlight``: plant codes to ring (e.g. the selected plants) and label.
    """
    import matplotlib

    matplotlib.use("Agg")  # no display: files only
    import matplotlib.pyplot as plt

    xmin, xmax, ymin, ymax = layout.extent()
    width = 8.0
    height = float(np.clip(width * (ymax - ymin) / max(xmax - xmin, 1e-9), 3.0, 12.0)) + 1.0
    figure, axis = plt.subplots(figsize=(width + 1.5, height))
    cmap = "YlOrRd" if env.variable in ("light", "temperature") else "viridis"
    mesh = axis.pcolormesh(env.x, env.y, env.grid, shading="nearest", cmap=cmap)
    bar = figure.colorbar(mesh, ax=axis, shrink=0.85)
    bar.set_label(f"{env.variable} ({env.unit})")
    plants = layout.positions()
    axis.scatter(plants[:, 0], plants[:, 1], s=10, c="#2e7d32", marker="o", linewidths=0, label="plants")
    if highlight:
        chosen = layout.positions(list(highlight))
        axis.scatter(chosen[:, 0], chosen[:, 1], s=90, facecolors="none", edgecolors="black", linewidths=1.6,
                     label="selected plants")
        for code, (px, py) in zip(highlight, chosen):
            axis.annotate(code, (px, py), xytext=(4, 4), textcoords="offset points", fontsize=7, weight="bold")
    s = env.sensors
    axis.scatter(s.xy[:, 0], s.xy[:, 1], s=36, c="white", edgecolors="black", marker="X", label="sensors")
    for (sx, sy), v in zip(s.xy, s.values):
        axis.annotate(format_number(v), (sx, sy), xytext=(3, -9), textcoords="offset points", fontsize=6)
    seen_kinds = set()
    for lm in layout.landmarks:
        marker, colour = _LANDMARK_STYLE.get(lm.kind, ("*", "#37474f"))
        pts = np.asarray(lm.points)
        label = lm.kind if lm.kind not in seen_kinds else None
        seen_kinds.add(lm.kind)
        if len(pts) > 1:
            axis.plot(pts[:, 0], pts[:, 1], "-", color=colour, linewidth=4, alpha=0.8, label=label)
        else:
            axis.scatter(pts[:, 0], pts[:, 1], marker=marker, s=80, c=colour, label=label)
        axis.annotate(lm.name, tuple(pts.mean(axis=0)), xytext=(5, 5), textcoords="offset points", fontsize=7,
                      color=colour)
    axis.set_xlim(xmin, xmax)
    axis.set_ylim(ymin, ymax)
    axis.set_aspect("equal")
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    loo = env.loo.get("rmse")
    score = f", leave-one-out RMSE {loo:.3g} {env.unit}" if loo == loo else ""
    axis.set_title(title or f"{env.variable}, {env.sensors.statistic} {iso_time(s.start)[:10]} to "
                   f"{iso_time(s.end)[:10]} ({env.method}{score})", fontsize=9)
    axis.legend(loc="upper left", bbox_to_anchor=(0.0, -0.08 * 8.0 / height - 0.04), ncol=6, fontsize=7,
                frameon=False)
    return png_bytes(figure, path, dpi=110)
