import numpy as np
import pytest

from phenomvs.geometry import convex_hull_volume, min_area_rectangle, oriented_box_extents


def _rot2(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


@pytest.mark.parametrize("angle", [0.0, 17.0, 45.0, 90.0, 133.0])
def test_min_area_rectangle_of_rotated_rectangle(angle):
    corners = np.array([[-0.3, -0.1], [0.3, -0.1], [0.3, 0.1], [-0.3, 0.1]])
    rng = np.random.default_rng(0)
    inside = rng.uniform([-0.3, -0.1], [0.3, 0.1], (500, 2))
    xy = np.vstack([corners, inside]) @ _rot2(angle).T + [5.0, -2.0]
    rect = min_area_rectangle(xy)
    assert rect.width == pytest.approx(0.6, abs=1e-9)
    assert rect.depth == pytest.approx(0.2, abs=1e-9)
    assert rect.area == pytest.approx(0.12, abs=1e-9)
    assert min(abs(rect.angle - angle % 180), 180 - abs(rect.angle - angle % 180)) < 1e-6
    # every point inside the rectangle's corners' bounding polygon: area check via corners
    assert np.isclose(np.linalg.norm(rect.corners[1] - rect.corners[0]) * np.linalg.norm(rect.corners[2] - rect.corners[1]), 0.12)


def test_min_area_rectangle_beats_axis_aligned_box_for_diagonal_shape():
    t = np.linspace(0, 1, 50)
    xy = np.column_stack([t, t]) + np.array([[0.0, 0.0]])
    rect = min_area_rectangle(np.vstack([xy, xy + [0.05, -0.05]]))
    assert rect.width == pytest.approx(np.sqrt(2), rel=1e-6)
    assert rect.depth == pytest.approx(np.hypot(0.05, 0.05), rel=1e-6)


def test_min_area_rectangle_degenerate_inputs():
    assert min_area_rectangle(np.array([[1.0, 2.0]])).width == 0.0
    segment = min_area_rectangle(np.array([[0, 0], [3, 4], [1.5, 2]], float))
    assert segment.width == pytest.approx(5.0) and segment.depth == 0.0
    with pytest.raises(ValueError):
        min_area_rectangle(np.zeros((0, 2)))


def test_convex_hull_volume_cube_sphere_and_flat():
    rng = np.random.default_rng(1)
    cube = rng.uniform(-0.5, 0.5, (4000, 3))
    cube = np.vstack([cube, np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T])
    assert convex_hull_volume(cube) == pytest.approx(1.0, abs=1e-12)
    v = rng.normal(size=(20000, 3))
    sphere = 0.1 * v / np.linalg.norm(v, axis=1, keepdims=True)
    assert convex_hull_volume(sphere) == pytest.approx(4 / 3 * np.pi * 0.1**3, rel=0.01)
    assert convex_hull_volume(rng.uniform(size=(100, 3)) * [1, 1, 0]) == 0.0
    assert convex_hull_volume(np.zeros((3, 3))) == 0.0


def test_oriented_box_extents_of_rotated_box():
    rng = np.random.default_rng(2)
    box = rng.uniform(-1, 1, (5000, 3)) * [0.2, 0.08, 0.01]
    from scipy.spatial.transform import Rotation

    rotated = box @ Rotation.random(random_state=3).as_matrix().T
    np.testing.assert_allclose(oriented_box_extents(rotated), [0.4, 0.16, 0.02], rtol=0.03)
