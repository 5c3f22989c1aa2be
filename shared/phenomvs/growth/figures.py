"""Growth figures: each plant's series with its fitted curve, and the mean curves of two groups."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from phenomvs.growth.curves import GrowthFit
from phenomvs.growth.observations import OBSERVABLE, Observations, days_since


def growth_png(obs: Observations, trait: str, fits: dict[str, GrowthFit] | None = None,
               comparison: dict | None = None, path: str | Path | None = None) -> bytes:
    """PNG of ``trait`` over days since the first capture.

    Left: every plant's captures (points) and its chosen fitted curve (line) from
    ``fits`` (``{plant: GrowthFit}``). Right, with ``comparison`` (the dict of
    :func:`phenomvs.growth.compare.compare`): the high and low groups' mean ± SD.
    Written to ``path`` when given; the bytes are returned.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    unit = OBSERVABLE.get(trait, "")
    origin = float(np.nanmin(obs.time))
    panels = 2 if comparison else 1
    figure, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 4.6), squeeze=False)
    axis = axes[0, 0]
    colours = plt.get_cmap("tab10")
    for i, plant in enumerate(obs.plants()):
        t, v = obs.series(plant, trait)
        if len(v) == 0:
            continue
        d = days_since(t, origin)
        colour = colours(i % 10)
        axis.plot(d, v, "o", color=colour, markersize=4, label=plant)
        fit = (fits or {}).get(plant)
        if fit is not None and fit.chosen is not None:
            grid = np.linspace(d.min(), d.max(), 100)
            axis.plot(grid, fit.chosen.predict(grid), "-", color=colour, linewidth=1)
    axis.set_xlabel("days since the first capture")
    axis.set_ylabel(f"{trait} ({unit})")
    axis.set_title(f"{trait}: captures and fitted curves", fontsize=10)
    axis.legend(fontsize=7, ncol=2)
    if comparison:
        axis = axes[0, 1]
        curves = comparison["curves"]
        days = np.asarray(curves["days"])
        groups = comparison["groups"]
        for name, colour in (("high", "#e65100"), ("low", "#1565c0")):
            mean = np.asarray(curves[name]["mean"], dtype=float)
            sd = np.nan_to_num(np.asarray(curves[name]["sd"], dtype=float))
            axis.plot(days, mean, "-o", color=colour, markersize=4,
                      label=f"{name} {groups['variable']} ({', '.join(groups[name])})")
            axis.fill_between(days, mean - sd, mean + sd, color=colour, alpha=0.15)
        final = comparison["final"]
        axis.set_title(f"{trait} by {groups['variable']} ({groups['rule']} {groups['threshold']:.4g}); "
                       f"final: {final['test']} p = {final['p']:.3g}", fontsize=9)
        axis.set_xlabel("days since the first capture")
        axis.set_ylabel(f"{trait} ({unit})")
        axis.legend(fontsize=7)
    return png_bytes(figure, path, dpi=100)


def png_bytes(figure, path: str | Path | None = None, dpi: int = 100) -> bytes:
    """A finished matplotlib figure as PNG bytes, also written to ``path`` when given; the figure is closed."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    plt.close(figure)
    data = buffer.getvalue()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_bytes(data)
    return data
