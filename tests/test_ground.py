"""Ground-plane search and the gravity frame, on primitive scenes in random poses."""

import numpy as np
import pytest

from phenomvs.cloud.ground import (
    GroundOptions,
    excess_green,
    find_ground,
    fit_plane_ransac,
    ground_alignment,
    rotation_between,
)
from scenes import apply, plate, potted_plant, random_pose


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_fit_plane_ransac_recovers_plane_among_outliers():
    rng = np.random.default_rng(3)
    inliers = plate(rng, 3000, [0, 0, 1.0], [1, 0, 0], [0, np.sqrt(0.5), np.sqrt(0.5)], 0.5, 0.5)
    outliers = rng.uniform(-1, 2, (2000, 3))
    normal, offset, mask = fit_plane_ransac(np.vstack([inliers, outliers]), 0.005, rng=rng)
    assert _angle(normal, np.array([0, -np.sqrt(0.5), np.sqrt(0.5)])) < 0.5
    assert mask[:3000].mean() > 0.99
    assert mask[3000:].mean() < 0.05


@pytest.mark.parametrize("a", [[1, 0, 0], [0, 0, 1], [0, 0, -1], [0.3, -0.2, 0.9]])
def test_rotation_between_is_proper_rotation_taking_a_to_b(a):
    a = np.asarray(a, float) / np.linalg.norm(a)
    r = rotation_between(a, [0, 0, 1])
    np.testing.assert_allclose(r @ a, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(6))
def test_ground_found_and_oriented_up_in_any_pose(seed):
    points, colors, _ = potted_plant(seed=seed)
    pose = random_pose(seed)
    ground = find_ground(apply(pose, points))
    assert ground is not None
    true_up = pose[:3, :3] @ [0, 0, 1]
    assert ground.normal @ true_up > 0, "normal must point into the plant's side"
    assert _angle(ground.normal, true_up) < 1.0
    aligned = apply(ground_alignment(ground), apply(pose, points))
    # soil back at z = 0 (within noise) and the stem top at its true height
    soil = slice(0, 12000)
    assert abs(np.median(aligned[soil, 2])) < 0.001
    assert aligned[:, 2].max() == pytest.approx(points[:, 2].max(), abs=0.003)


def test_ground_found_without_pot_walls_or_colour():
    points, _, _ = potted_plant(seed=7, with_pot=False, with_rim=False)
    ground = find_ground(points)
    assert ground is not None and ground.normal[2] > 0.999


def test_cloud_without_ground_gives_none():
    points, _, labels = potted_plant(seed=8)
    assert find_ground(points[labels > 0]) is None


def test_up_hint_restricts_tilt():
    points, _, _ = potted_plant(seed=9)
    assert find_ground(points, up=np.array([0, 0, 1.0])) is not None
    # With an up far from the true one, the soil is out of reach of max_tilt_deg.
    assert find_ground(points, up=np.array([1.0, 0, 0]), options=GroundOptions(max_tilt_deg=20)) is None


def test_labels_orient_the_ground():
    points, _, labels = potted_plant(seed=10)
    flipped = points * [1, 1, -1]  # upside down: the labels must still say where the plant is
    ground = find_ground(flipped, plant=labels > 0)
    assert ground is not None and ground.normal[2] < -0.999


def test_excess_green_orders_plant_above_soil():
    g = excess_green(np.array([[0.2, 0.6, 0.1], [0.4, 0.3, 0.2], [0, 0, 0]]))
    assert g[0] > 0.3 > g[1] and g[2] == 0.0
