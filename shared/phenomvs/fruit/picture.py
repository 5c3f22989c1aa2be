"""A picture of a measured fruit: a side view and a top view in the fruit frame, with its diameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Drawing colour of the points of each origin (capture A, capture B, completion) without colours.
ORIGIN_COLOURS = ("#e53935", "#1e88e5", "#9e9e9e")


def fruit_picture(path: str | Path, measurement, max_points: int = 20_000) -> Path:
    """Write a PNG: side view (x-z) and top view (x-y), the vertical diameter as a line from the
    table to the top, the transverse one as a circle of that diameter seen from above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result = measurement.result
    points, origin = measurement.points, measurement.origin
    rng = np.random.default_rng(0)
    pick = np.arange(len(points)) if len(points) <= max_points else rng.choice(len(points), max_points, replace=False)
    p, o = points[pick], origin[pick]
    colours = (measurement.colors[pick] if measurement.colors is not None
               else np.array([matplotlib.colors.to_rgb(ORIGIN_COLOURS[i]) for i in o]))
    mm = 1000.0
    fig, (side, top) = plt.subplots(1, 2, figsize=(9, 4.5))
    side.scatter(p[:, 0] * mm, p[:, 2] * mm, c=colours, s=1, linewidths=0)
    vertical, transverse = result["vertical_diameter"], result["transverse_diameter"]
    if vertical is not None:
        side.plot([0, 0], [0, vertical * mm], "k-", lw=1)
        side.text(1, vertical * mm / 2, f"VD {vertical * mm:.1f} mm", fontsize=8)
    side.axhline(0, color="#795548", lw=1)
    side.set(xlabel="x (mm)", ylabel="z (mm)", title="side (table at z = 0)", aspect="equal")
    top.scatter(p[:, 0] * mm, p[:, 1] * mm, c=colours, s=1, linewidths=0)
    if transverse is not None:
        angle = np.linspace(0, 2 * np.pi, 200)
        top.plot(0.5 * transverse * mm * np.cos(angle), 0.5 * transverse * mm * np.sin(angle), "k--", lw=0.8)
        top.set_title(f"top: TD {transverse * mm:.1f} mm")
    top.set(xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
    volume, index = result["fruit_volume"], result["fruit_shape_index"]
    volume_text = "null" if volume is None else f"{volume * 1e6:.2f} cm³"
    index_text = "null" if index is None else f"{index:.3f}"
    fig.suptitle(f"fruit: {result['captures']} capture(s), volume {volume_text}, shape index {index_text}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
