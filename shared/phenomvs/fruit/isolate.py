"""The fruit alone: table removed, stray points dropped, the largest compact piece kept.

Colour is a hint only (green fruit on a green mat exist): it removes table-coloured points in the
thin band just above the table where the table's own noise would otherwise cling to the fruit.

Two fruits that touch make one connected piece; seen from above they are still two bodies: the
piece's outline, opened by a disc wider than a pedicle and narrower than a fruit, falls apart at
the contact or stays a pinched, far from convex shape (:func:`top_view_bodies`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError, cKDTree

from phenomvs.cloud.components import connected_pieces
from phenomvs.cloud.filters import neighbour_distance, statistical_outlier_mask
from phenomvs.errors import PhenoMVSError
from phenomvs.fruit.shape import feret_diameters
from phenomvs.fruit.table import TablePlane

#: Fewest points the fruit needs for its traits.
MIN_FRUIT_POINTS = 200
#: A second compact piece with at least this share of the fruit's points and of its height is
#: a second fruit (not a crumb of the table or a halo of outliers).
SECOND_FRUIT_SHARE = 0.25
#: Radius of the disc that opens the top-view outline, as a share of the outline's smallest width:
#: it erases a pedicle lying sideways (at most 4 mm across, on a fruit at least 14 mm wide) and the
#: neck where two fruits touch, and leaves a fruit's body.
OPENING_SHARE = 0.15
#: A second body of the opened outline with at least this share of the largest's area is a second
#: fruit touching the first (a half-size fruit has a quarter of the area).
SECOND_BODY_AREA = 0.08
#: Least solidity (area over convex-hull area) of one fruit's opened outline: a fruit is nearly
#: convex seen from above, lobes, shoulders and a pedicle dip included (0.96-0.98 on twin fruits
#: in both poses), where two round fruits side by side give about 0.9 or less.
MIN_SOLIDITY = 0.93


@dataclass(frozen=True)
class TopView:
    """The outline of a piece seen from above, opened: how many bodies it has, the second's area as
    a share of the largest's (0 when one), and the largest's solidity (area / convex-hull area)."""

    bodies: int
    second_share: float
    solidity: float


@dataclass(frozen=True)
class IsolatedFruit:
    """Indices (M,) into the capture of the fruit's points, what was dropped on the way, and the
    fruit's outline seen from above (one body, or the capture would have been refused)."""

    indices: np.ndarray
    height: float
    dropped_outliers: int
    dropped_band: int
    pieces: int
    top_view: TopView


def isolate_fruit(points: np.ndarray, table: TablePlane, colors: np.ndarray | None = None,
                  name: str = "cloud") -> IsolatedFruit:
    """The fruit's points of a capture (points (N, 3) m, its table, optional colours (N, 3) in [0, 1]).

    Raises :class:`PhenoMVSError` when nothing fruit-sized stands on the table, or when two
    objects of fruit size do (one fruit a capture), apart or touching.
    """
    height = table.height(points)
    band_top = 3.0 * table.threshold
    upper = np.flatnonzero(height > band_top)
    if len(upper) < MIN_FRUIT_POINTS:
        raise PhenoMVSError(f"{name}: only {len(upper)} points stand above the table ({MIN_FRUIT_POINTS} needed): "
                            f"is there a fruit on it?")
    kept = upper[statistical_outlier_mask(points[upper], k=16, std_ratio=2.0)]
    dropped_outliers = len(upper) - len(kept)
    gap = max(neighbour_distance(points[kept], k=4, percentile=90.0), 1e-4)
    piece, sizes = connected_pieces(points[kept], 1.5 * gap)
    order = np.argsort(sizes)[::-1]
    piece_height = np.array([height[kept[piece == p]].max() for p in order[: min(len(order), 8)]])
    compact = [p for p, h in zip(order[:8], piece_height) if _is_compact(points[kept[piece == p]], h, table)]
    if not compact:
        raise PhenoMVSError(f"{name}: nothing fruit-shaped stands on the table (the pieces above it are flat or "
                            f"thin): capture one fruit lying on the table")
    fruit_piece = compact[0]
    fruit_height = float(height[kept[piece == fruit_piece]].max())
    for other in compact[1:]:
        other_height = float(height[kept[piece == other]].max())
        if sizes[other] >= SECOND_FRUIT_SHARE * sizes[fruit_piece] and other_height >= 0.5 * fruit_height:
            centres = [points[kept[piece == p]].mean(axis=0) for p in (fruit_piece, other)]
            raise PhenoMVSError(f"{name}: two fruit-sized objects on the table ({sizes[fruit_piece]} and "
                                f"{sizes[other]} points, {1000 * np.linalg.norm(centres[0] - centres[1]):.0f} mm "
                                f"apart): capture one fruit at a time, or crop the cloud to one")
    fruit = kept[piece == fruit_piece]
    if len(fruit) < MIN_FRUIT_POINTS:
        raise PhenoMVSError(f"{name}: the fruit has only {len(fruit)} points ({MIN_FRUIT_POINTS} needed)")
    frame = table.frame(points[fruit])
    view = top_view_bodies(points[fruit] @ frame[:2, :3].T + frame[:2, 3], gap)
    if view.second_share >= SECOND_BODY_AREA or view.solidity < MIN_SOLIDITY:
        found = (f"its outline seen from above is two bodies, the second {100 * view.second_share:.0f} % of the "
                 f"first's area" if view.second_share >= SECOND_BODY_AREA else
                 f"its outline seen from above is pinched (solidity {view.solidity:.2f}, one fruit gives "
                 f"{MIN_SOLIDITY:.2f} or more)")
        raise PhenoMVSError(f"{name}: two fruits touch on the table ({found}): capture one fruit at a time, or "
                            f"move them apart")

    # The band just above the table: fruit points near the contact, and table noise. Keep the
    # points that continue the fruit (near its points) and do not look like the table.
    band = np.flatnonzero((height > table.threshold) & (height <= band_top))
    band_kept = np.zeros(0, dtype=np.int64)
    if len(band):
        near = np.isfinite(cKDTree(points[fruit]).query(points[band], distance_upper_bound=2.0 * gap)[0])
        if colors is not None:
            near &= ~_table_coloured(colors, table.inliers, band, fruit)
        band_kept = band[near]
    indices = np.sort(np.concatenate([fruit, band_kept]))
    return IsolatedFruit(indices=indices, height=fruit_height, dropped_outliers=int(dropped_outliers),
                         dropped_band=int(len(band) - len(band_kept)), pieces=len(sizes), top_view=view)


def top_view_bodies(xy: np.ndarray, spacing: float) -> TopView:
    """The bodies of a piece seen from above: its points projected on the table, xy (N, 2) m, with
    ``spacing`` (m) the gap nearly every point has a few neighbours within.

    The points are rasterised at half the spacing, closed and filled (a solid outline, whatever
    the density), then opened by a disc of :data:`OPENING_SHARE` of the outline's smallest width.
    """
    xy = np.asarray(xy, dtype=np.float64)
    cell = 0.5 * spacing
    close_radius = 2  # cells: one spacing, the largest hole between neighbouring points
    radius = max(2, int(round(OPENING_SHARE * feret_diameters(xy)[1] / cell)))
    margin = close_radius + radius + 1
    index = np.floor((xy - xy.min(axis=0)) / cell).astype(np.int64) + margin
    grid = np.zeros(index.max(axis=0) + margin + 1, dtype=bool)
    grid[index[:, 0], index[:, 1]] = True
    grid = ndimage.binary_fill_holes(ndimage.binary_closing(grid, _disc(close_radius)))
    opened = ndimage.binary_opening(grid, _disc(radius))
    labels, count = ndimage.label(opened)
    if count == 0:  # thinner everywhere than the disc: not a fruit's outline, nothing to split
        return TopView(bodies=0, second_share=0.0, solidity=1.0)
    areas = np.bincount(labels.ravel())[1:]
    order = np.argsort(areas)[::-1]
    second = float(areas[order[1]] / areas[order[0]]) if count > 1 else 0.0
    cells = np.argwhere(labels == order[0] + 1)
    corners = (cells[:, None, :] + np.array([[0, 0], [0, 1], [1, 0], [1, 1]])[None]).reshape(-1, 2)
    try:
        hull_area = ConvexHull(corners).volume  # in 2D, Qhull's volume is the area
    except QhullError:
        return TopView(bodies=int(count), second_share=second, solidity=1.0)
    return TopView(bodies=int(count), second_share=second, solidity=float(areas[order[0]] / hull_area))


def _disc(radius: int) -> np.ndarray:
    """A disc-shaped structuring element (2r + 1, 2r + 1) of ``radius`` cells."""
    offset = np.arange(-radius, radius + 1)
    return offset[:, None] ** 2 + offset[None, :] ** 2 <= radius ** 2


def _is_compact(piece_points: np.ndarray, piece_height: float, table: TablePlane) -> bool:
    """A fruit stands up from the table: its height is a good share of its width, and it is not a
    speck (a few points of noise)."""
    if len(piece_points) < 30:
        return False
    flat = piece_points - np.outer(table.height(piece_points), table.normal)
    width = float(np.max(np.ptp(flat, axis=0)))
    return piece_height >= 0.3 * width and piece_height > 5 * table.threshold


def _table_coloured(colors: np.ndarray, table_index: np.ndarray, band: np.ndarray, fruit: np.ndarray) -> np.ndarray:
    """(len(band),) band points whose colour is nearer the table's than the fruit's (both as a
    mean and a spread); none at all when the two colours cannot be told apart."""
    table_rgb = colors[table_index]
    fruit_rgb = colors[fruit]
    if len(table_rgb) < 10:
        return np.zeros(len(band), dtype=bool)
    t_mean, f_mean = table_rgb.mean(axis=0), fruit_rgb.mean(axis=0)
    t_sd = table_rgb.std(axis=0).mean() + 1e-3
    f_sd = fruit_rgb.std(axis=0).mean() + 1e-3
    if np.linalg.norm(t_mean - f_mean) < 2.0 * max(t_sd, f_sd):
        return np.zeros(len(band), dtype=bool)
    to_table = np.linalg.norm(colors[band] - t_mean, axis=1) / t_sd
    to_fruit = np.linalg.norm(colors[band] - f_mean, axis=1) / f_sd
    return to_table < to_fruit
