"""Plant isolation in the gravity frame: ground, pot rim, outliers, detached pieces, neighbours."""

import numpy as np

from phenomvs.cloud.isolate import IsolationOptions, isolate_plant
from scenes import PLANT_RGB, POT_RGB, potted_plant


def _scores(mask, labels):
    return mask[labels > 0].mean(), mask[labels == 0].mean()


def test_plant_kept_pot_rim_and_soil_dropped():
    points, colors, labels = potted_plant(seed=1)
    mask, report = isolate_plant(points, colors, ground_found=True, ground_rms=0.0005)
    kept_plant, kept_background = _scores(mask, labels)
    assert kept_plant > 0.98
    assert kept_background < 0.002
    assert report.ground_furniture > 1000  # the rim above the clearance was recognised as pot


def test_rim_dropped_by_shape_without_colours():
    points, _, labels = potted_plant(seed=2)
    mask, _ = isolate_plant(points, None, ground_found=True, ground_rms=0.0005)
    assert _scores(mask, labels)[1] < 0.002


def test_scattered_outliers_and_floating_cluster_dropped():
    points, colors, labels = potted_plant(seed=3)
    rng = np.random.default_rng(3)
    scattered = rng.uniform([-0.4, -0.4, 0.0], [0.4, 0.4, 0.7], (500, 3))
    floating = rng.normal([0.1, 0.1, 0.65], 0.004, (80, 3))  # a small blob 15 cm above the stem top
    points = np.vstack([points, scattered, floating])
    labels = np.concatenate([labels, np.zeros(580, int)])
    mask, _ = isolate_plant(points, None, ground_found=True, ground_rms=0.0005)
    assert mask[-580:].mean() < 0.05
    assert points[mask, 2].max() < 0.505
    assert _scores(mask, labels)[0] > 0.98


def test_detached_leaf_kept_neighbour_plant_dropped():
    points, _, labels = potted_plant(seed=4)
    leaf = labels == 2
    # Cut a 2 cm gap into the plant: move the first leaf outward (it stays within attach_distance).
    first_leaf = leaf & (points[:, 0] > 0.01) & (points[:, 2] < 0.25)
    points[first_leaf] += [0.02, 0, 0]
    neighbour, _, _ = potted_plant(seed=5, with_pot=False, with_rim=False)
    neighbour = neighbour[neighbour[:, 2] > 0.01] + [1.0, 0, 0]
    all_points = np.vstack([points, neighbour])
    mask, report = isolate_plant(all_points, None, ground_found=True, ground_rms=0.0005)
    assert mask[: len(points)][first_leaf].mean() > 0.99
    assert mask[len(points):].mean() == 0.0
    assert report.detached >= len(neighbour) * 0.9


def test_without_ground_everything_connected_is_plant():
    points, _, labels = potted_plant(seed=6, with_pot=False, with_rim=False)
    plant = points[labels > 0]
    mask, report = isolate_plant(plant, None, ground_found=False)
    assert mask.mean() > 0.99 and report.below_clearance == 0


def test_explicit_voxel_and_clearance_are_used():
    points, _, _ = potted_plant(seed=7)
    _, report = isolate_plant(points, None, ground_found=True, options=IsolationOptions(clearance=0.02, voxel_size=0.01))
    assert report.clearance == 0.02 and report.voxel_size == 0.01


def test_dark_low_piece_dropped_by_colour_even_if_not_ring():
    points, colors, labels = potted_plant(seed=8, with_pot=False, with_rim=False)
    rng = np.random.default_rng(8)
    label_tag = rng.uniform([0.12, -0.02, 0.005], [0.16, 0.02, 0.02], (400, 3))  # a plant label stuck in the soil
    points = np.vstack([points, label_tag])
    colors = np.vstack([colors, np.tile(POT_RGB, (400, 1))]).astype(np.float32)
    mask, _ = isolate_plant(points, colors, ground_found=True, ground_rms=0.0005)
    assert mask[-400:].mean() == 0.0


def test_large_pieces_join_across_a_lost_stem_only_with_the_second_tier():
    """A reconstruction that lost the stem between two leaf clusters: whole leaves float 15 cm above the rest.

    Pieces that large (a tenth of the core or more) join across ``large_attach_distance``; a small blob at the
    same height still counts as a stereo floater.
    """
    points, _, labels = potted_plant(seed=7, with_pot=False, with_rim=False)
    points = points[labels > 0]
    rng = np.random.default_rng(7)
    top = points[:, 2].max()
    upper_leaves = rng.uniform([-0.05, 0.03, top + 0.148], [0.05, 0.07, top + 0.152], (len(points) // 3, 3))
    blob = rng.normal([-0.15, -0.1, top + 0.15], 0.003, (60, 3))
    cloud = np.vstack([points, upper_leaves, blob])
    upper = slice(len(points), len(points) + len(upper_leaves))

    plain, _ = isolate_plant(cloud, None, ground_found=True, options=IsolationOptions(attach_distance=0.1))
    assert plain[upper].mean() == 0.0  # 15 cm is past the plain attach distance

    two_tier = IsolationOptions(attach_distance=0.1, large_attach_distance=0.2)
    mask, _ = isolate_plant(cloud, None, ground_found=True, options=two_tier)
    assert mask[upper].mean() > 0.99
    assert mask[-len(blob):].mean() == 0.0
    assert mask[: len(points)].mean() > 0.98


def test_a_small_green_sheet_beside_the_stem_is_kept_a_floater_or_grey_sheet_is_not():
    """The canopy hides the lowest leaf: patches of its blade float beside the stem, its petiole lost.

    They are as small as a stereo floater (here 60 points, a fifth of the fewest a piece needs by size), but flat
    and green; a ball of the same size and colour, or a grey sheet, is dropped.
    """
    points, colors, _ = potted_plant(seed=9)
    rng = np.random.default_rng(9)
    green_sheet = np.column_stack([rng.uniform(0.015, 0.035, 60), rng.uniform(-0.01, 0.01, 60),
                                   0.07 + rng.normal(0.0, 0.0005, 60)])
    green_ball = rng.normal([-0.03, 0.0, 0.08], 0.004, (60, 3))
    grey_sheet = green_sheet + [-0.02, 0.04, 0.03]
    cloud = np.vstack([points, green_sheet, green_ball, grey_sheet])
    rgb = np.vstack([colors, np.tile(PLANT_RGB, (120, 1)), np.tile(POT_RGB, (60, 1))]).astype(np.float32)
    mask, _ = isolate_plant(cloud, rgb, ground_found=True, ground_rms=0.0005)
    n = len(points)
    assert mask[n:n + 60].all()
    assert not mask[n + 60:].any()
    # without colours the shape alone decides: the sheets are kept, the ball is not
    mask, _ = isolate_plant(cloud, None, ground_found=True, ground_rms=0.0005)
    assert mask[n:n + 60].all() and mask[n + 120:].all()
    assert not mask[n + 60:n + 120].any()
