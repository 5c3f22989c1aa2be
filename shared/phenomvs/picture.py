"""A picture of a measured plant for a person to check at a glance.

Two orthographic side views (along y and along x) of the plant's points in
the gravity frame, coloured by organ, with the stem axis and the numbered
nodes drawn on top.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenomvs.labels import Organ

#: Drawing colour of each organ class.
ORGAN_COLOURS = {
    Organ.BACKGROUND: "#9e9e9e",
    Organ.STEM: "#8d6e63",
    Organ.LEAF: "#43a047",
    Organ.FRUIT: "#e53935",
    Organ.FLOWER: "#fdd835",
    Organ.PEDUNCLE: "#6d4c41",
}


def plant_picture(
    path: str | Path,
    points: np.ndarray,
    labels: np.ndarray | None = None,
    stem_axis: np.ndarray | None = None,
    nodes: np.ndarray | None = None,
    title: str = "",
    max_points: int = 60_000,
) -> Path:
    """Write a PNG of the plant from two sides.

    Parameters
    ----------
    path : where the PNG goes
    points : (N, 3) metres, gravity frame (z up)
    labels : (N,) organ codes, optional (all drawn as leaf colour otherwise)
    stem_axis : (Q, 3) polyline of the main stem, optional
    nodes : (M, 3) node positions, numbered 1.. bottom up, optional
    """
    import matplotlib

    matplotlib.use("Agg")  # no display: write files only
    import matplotlib.pyplot as plt

    points = np.asarray(points, dtype=np.float64)
    rng = np.random.default_rng(0)
    shown = np.arange(len(points)) if len(points) <= max_points else rng.choice(len(points), max_points, replace=False)
    codes = np.full(len(points), int(Organ.LEAF)) if labels is None else np.asarray(labels)
    colours = np.array([ORGAN_COLOURS.get(int(c), "#9e9e9e") for c in range(max(ORGAN_COLOURS) + 1)])
    point_colours = colours[np.clip(codes[shown], 0, len(colours) - 1)]

    height = float(np.ptp(points[:, 2])) if len(points) else 1.0
    figure, axes = plt.subplots(1, 2, figsize=(10, 7), sharey=True)
    for axis, (horizontal, name) in zip(axes, [(0, "x"), (1, "y")]):
        axis.scatter(points[shown, horizontal], points[shown, 2], s=0.3, c=point_colours, linewidths=0)
        if stem_axis is not None and len(stem_axis):
            axis.plot(stem_axis[:, horizontal], stem_axis[:, 2], color="black", linewidth=1.2)
        if nodes is not None and len(nodes):
            axis.scatter(nodes[:, horizontal], nodes[:, 2], s=18, facecolors="none", edgecolors="blue", linewidths=1)
            for number, node in enumerate(nodes, start=1):
                axis.annotate(str(number), (node[horizontal], node[2]), xytext=(4, 0), textcoords="offset points",
                              fontsize=7, color="blue", va="center")
        axis.set_aspect("equal")
        axis.set_xlabel(f"{name} (m)")
        axis.grid(True, linewidth=0.3, alpha=0.5)
    axes[0].set_ylabel("height above ground (m)")
    axes[0].set_ylim(min(0.0, float(points[:, 2].min(initial=0.0))) - 0.02 * height, float(points[:, 2].max(initial=0.0)) + 0.05 * height)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
