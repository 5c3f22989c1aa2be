"""Isolation of the plant from ground, pot, background and floating outliers.

Works in the gravity frame (``z`` up, ground at ``z = 0`` when it was found).
The plant is what stands above the ground and hangs together: points are
binned into voxels and the voxels joined into connected pieces
(26-neighbourhood). The largest piece near the ground's centre is the
plant's core; other pieces are kept when a chain of small gaps ties them to
it (a leaf cut off by a hole in the cloud), or, optionally, a chain of wider
gaps between large pieces ties them (leaves of a reconstructed plant whose thin
stem the stereo lost), they are not specks (floating stereo outliers are small
against the plant, and round; a small piece that is a green sheet is a patch of
a leaf the canopy hides, whose petiole the stereo lost), and they are not ground
furniture (a pot rim: low, hollow and ring-shaped around the stem; a low piece
that is not green, when colours are known). Without a ground there is no scene to
cut the plant from, and only pieces floating far from the rest are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from phenomvs.cloud.components import connected_pieces
from phenomvs.cloud.filters import neighbour_distances, voxel_keys
from phenomvs.cloud.ground import excess_green

#: Most points the spacing statistics are taken from.
SPACING_POINTS = 1_000_000
#: A piece too small to be kept by its size is kept when it holds at least SHEET_POINTS points that lie in a sheet
#: (their least spread at most SHEET_FLATNESS of the next: leaf pieces 0.2-0.43 on the twins, stereo floaters
#: 0.8-0.95) and, where colours are known, are green.
SHEET_POINTS = 20
SHEET_FLATNESS = 0.5


@dataclass(frozen=True)
class IsolationOptions:
    """Settings of :func:`isolate_plant` (metres).

    ``clearance``: least height above the ground of a plant point (``None``:
    from the ground's roughness and the point spacing); ``voxel_size``: the
    connectivity voxel (``None``: from the gaps between points);
    ``attach_distance``: a detached piece this close to the core is plant;
    ``far_distance``: without a ground, only pieces further than this from
    the rest are dropped; ``min_piece_fraction``: smaller pieces (relative to
    the core) are specks; ``rim_height``: pieces wholly below this may be pot
    or tray; ``large_attach_distance``: pieces of at least
    ``large_piece_fraction`` of the core join each other across gaps up to this
    wide (``None``: no such second tier). Meant for clouds already cropped to the
    plant (a reconstruction's dense stage does that), where a large piece above
    the ground is a leaf whose petiole or stem segment is missing, not clutter.
    """

    clearance: float | None = None
    voxel_size: float | None = None
    attach_distance: float = 0.05
    far_distance: float = 0.2
    min_piece_fraction: float = 0.01
    rim_height: float = 0.04
    large_attach_distance: float | None = None
    large_piece_fraction: float = 0.1


@dataclass
class IsolationReport:
    """What :func:`isolate_plant` kept and dropped, in points."""

    kept: int = 0
    below_clearance: int = 0
    detached: int = 0
    ground_furniture: int = 0
    pieces: int = 0
    voxel_size: float = 0.0
    clearance: float = 0.0
    notes: list[str] = field(default_factory=list)


def isolate_plant(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    ground_found: bool = True,
    ground_rms: float = 0.0,
    options: IsolationOptions = IsolationOptions(),
) -> tuple[np.ndarray, IsolationReport]:
    """Mask (N,) of the plant's points in a gravity-aligned cloud, and a report.

    Parameters
    ----------
    points : (N, 3) float, metres, gravity frame
    colors : (N, 3) float in [0, 1], optional (a hint for pots, never required)
    ground_found : whether ``z = 0`` is a measured ground plane
    ground_rms : RMS distance (m) of the ground's supporting points
    """
    points = np.asarray(points, dtype=np.float64)
    report = IsolationReport()
    # Spacing statistics from at most a million points: a denser cloud only closes gaps further.
    sample = np.arange(len(points))
    if len(points) > SPACING_POINTS:
        sample = np.sort(np.random.default_rng(0).choice(len(points), SPACING_POINTS, replace=False))
    probe, distance = neighbour_distances(points[sample], k=16)
    probe = sample[probe]
    spacing = float(np.median(distance[:, 0])) if len(distance) else 0.0

    candidate = np.ones(len(points), dtype=bool)
    if ground_found:
        clearance = options.clearance
        if clearance is None:
            clearance = float(np.clip(3.0 * ground_rms + spacing, 1e-3, 0.01))
        candidate = points[:, 2] > clearance
        report.clearance = clearance
        report.below_clearance = int((~candidate).sum())
    index = np.flatnonzero(candidate)
    mask = np.zeros(len(points), dtype=bool)
    if len(index) == 0:
        report.notes.append("no point stands above the ground")
        return mask, report

    voxel = options.voxel_size or _connectivity_voxel(distance, candidate[probe])
    report.voxel_size = voxel
    piece_of_point, piece_sizes = connected_pieces(points[index], voxel)
    report.pieces = len(piece_sizes)

    keep_piece = _pieces_to_keep(points[index], None if colors is None else colors[index],
                                 piece_of_point, piece_sizes, ground_found, options, report)
    kept = keep_piece[piece_of_point]
    mask[index[kept]] = True
    report.kept = int(mask.sum())
    return mask, report


def _connectivity_voxel(distance: np.ndarray, above: np.ndarray) -> float:
    """The voxel (m) whose 26-neighbourhood bridges the gaps between a plant's points.

    From the distance to the 16th neighbour, not the 1st (fused stereo clouds
    repeat points, which hides their gaps), over most of the plant: the 90th
    percentile over the sampled points above the ground.
    """
    if distance.size == 0:
        return 2e-3
    gap = distance[above, -1] if above.sum() >= 50 else distance[:, -1]
    return float(np.clip(0.75 * np.percentile(gap, 90), 2e-3, 0.02))


def _pieces_to_keep(points, colors, piece_of_point, piece_sizes, ground_found, options, report):
    n_pieces = len(piece_sizes)
    furniture = np.zeros(n_pieces, dtype=bool)
    if ground_found:
        top = np.full(n_pieces, -np.inf)
        np.maximum.at(top, piece_of_point, points[:, 2])
        low = np.flatnonzero((piece_sizes >= 10) & (top < options.rim_height))
        members_of = _members_by_piece(piece_of_point, piece_sizes)
        for piece in low:
            members = members_of(piece)
            furniture[piece] = _is_ring(points[members]) or _is_not_green(colors, members)
    sizes = np.where(furniture, 0, piece_sizes)
    if sizes.max() == 0:  # everything looks like furniture: a tiny plant; trust size alone
        furniture[:] = False
        sizes = piece_sizes
    core = _core_piece(points, piece_of_point, sizes, ground_found)
    keep = np.zeros(n_pieces, dtype=bool)
    keep[core] = True

    # Every piece may carry a chain (a sparse stem falls apart in specks), but specks are not kept.
    big_enough = sizes >= max(10, options.min_piece_fraction * sizes[core])
    if ground_found:
        links = [_links(sizes > 0, points, piece_of_point, options.attach_distance)]
        if options.large_attach_distance:
            large = sizes >= options.large_piece_fraction * sizes[core]
            links.append(_links(large, points, piece_of_point, options.large_attach_distance,
                                thinning=options.attach_distance / 4.0))
        joined = _joined_to(core, n_pieces, links) & (sizes > 0)
        # The canopy hides the lowest leaf from most cameras: a few patches of its blade are left, its petiole is
        # lost, and they float beside the stem as pieces as small as a stereo floater, but flat and green.
        asked = np.flatnonzero(joined & ~big_enough & (sizes >= SHEET_POINTS))
        sheet = np.zeros(n_pieces, dtype=bool)
        sheet[asked] = [_is_green_sheet(points, colors, members_of(piece)) for piece in asked]
        keep = joined & (big_enough | keep | sheet)
    else:
        # No ground, no scene to cut the plant from: the cloud is a plant already cut out (an organ
        # cloud of another pipeline, a sparse scan in fragments). Only what floats far off goes.
        links = [_links(sizes > 0, points, piece_of_point, options.far_distance)]
        keep = _joined_to(core, n_pieces, links) & (sizes > 0)
    report.ground_furniture = int(piece_sizes[furniture].sum())
    report.detached = int(piece_sizes[~keep & ~furniture].sum())
    return keep


def _core_piece(points, piece_of_point, sizes, ground_found) -> int:
    """The piece that is the plant itself: the largest, preferring pieces near the ground's centre.

    The gravity frame puts the centre of the ground patch at x = y = 0, so
    the measured plant stands there; a neighbour in the next pot, however
    large, stands aside.
    """
    if not ground_found:
        return int(np.argmax(sizes))
    radial = np.hypot(points[:, 0], points[:, 1])
    nearest = np.full(len(sizes), np.inf)
    np.minimum.at(nearest, piece_of_point, radial)
    return int(np.argmax(sizes / (1.0 + (nearest / 0.1) ** 2)))


def _links(eligible: np.ndarray, points, piece_of_point, distance: float,
           thinning: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(a, b)`` of ``eligible`` pieces (bool per piece) with a gap no wider than ``distance``.

    The gaps are measured between points thinned to ``thinning`` (default: a
    quarter of ``distance``), which keeps the pair search small.
    """
    chosen = eligible[piece_of_point]
    thin_points, thin_piece = _thin(points[chosen], piece_of_point[chosen], thinning or distance / 4.0)
    pairs = cKDTree(thin_points).query_pairs(distance, output_type="ndarray")
    a, b = thin_piece[pairs[:, 0]], thin_piece[pairs[:, 1]]
    between = a != b
    return a[between], b[between]


def _joined_to(core: int, n_pieces: int, links: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Pieces (bool per piece) joined to ``core`` by a chain of ``links`` (single linkage over the pieces:
    a sparse single-view scan falls apart in fragments that only a chain of small gaps ties to the stem)."""
    a = np.concatenate([pair[0] for pair in links])
    b = np.concatenate([pair[1] for pair in links])
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_pieces, n_pieces))
    _, group = connected_components(graph, directed=False)
    return group == group[core]


def _thin(points: np.ndarray, piece: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per voxel and piece, with its piece id."""
    keys, _ = voxel_keys(points, voxel)
    _, first = np.unique(np.column_stack([keys, piece]), axis=0, return_index=True)
    return points[first], piece[first]


def _members_by_piece(piece_of_point: np.ndarray, piece_sizes: np.ndarray):
    """A function from a piece's id to the indices of its points. The points are grouped by piece once, so that
    each piece asked about costs its own size, not the cloud's."""
    order = np.argsort(piece_of_point, kind="stable")
    starts = np.concatenate([[0], np.cumsum(piece_sizes)])
    return lambda piece: order[starts[piece]:starts[piece + 1]]


def _is_green_sheet(points: np.ndarray, colors: np.ndarray | None, members: np.ndarray) -> bool:
    """Whether the ``members`` of a piece lie in a green sheet: their least spread at most SHEET_FLATNESS of the
    next (square roots of the covariance's eigenvalues) and, where ``colors`` are known, their median excess
    green not below 0."""
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(points[members].T)), 0.0))
    return bool(spread[0] <= SHEET_FLATNESS * spread[1]) and not _is_not_green(colors, members)


def _is_ring(points: np.ndarray) -> bool:
    """A hollow ring around the vertical axis through the origin (a pot rim)."""
    radius = np.hypot(points[:, 0], points[:, 1])
    angle = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
    covered = np.unique((angle // 10).astype(int)).size * 10
    return covered >= 270 and np.percentile(radius, 5) > 0.6 * np.percentile(radius, 95)


def _is_not_green(colors: np.ndarray | None, members: np.ndarray) -> bool:
    if colors is None:
        return False
    return float(np.median(excess_green(colors[members]))) < 0.0
