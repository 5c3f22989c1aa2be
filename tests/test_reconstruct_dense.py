"""Dense stereo geometry on a synthetic textured plane: rectification, SGBM, depths in each view, normals."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from phenomvs.reconstruct import dense  # noqa: E402


def look_at(centre, target, up=(0, 0, 1.0)):
    """World-to-camera R, t (COLMAP: x right, y down, z forward) of a camera at ``centre`` looking at ``target``."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def render_plane(view, texture, extent):
    """Image of the plane z = 0 carrying ``texture`` over [-extent, extent]^2 (m), pixel centres at +0.5."""
    n = texture.shape[0]
    # texture pixel (i + 0.5) -> plane coordinate; plane (x, y, 0) -> image via K [r1 r2 t].
    A = np.array([[2 * extent / n, 0, -extent], [0, 2 * extent / n, -extent], [0, 0, 1.0]])
    S = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])  # OpenCV integer centres -> +0.5 convention
    H = view.K @ np.column_stack([view.R[:, 0], view.R[:, 1], view.t]) @ A @ S
    shift = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
    return cv2.warpPerspective(texture, shift @ H, (view.width, view.height), flags=cv2.INTER_LINEAR)


def true_depth(view):
    ys, xs = np.mgrid[0:view.height, 0:view.width]
    rays = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs, dtype=float)], -1) @ np.linalg.inv(view.K).T
    rays_world = rays @ view.R  # R^T applied to each ray
    c = view.centre
    s = -c[2] / rays_world[..., 2]  # distance along the ray (camera-frame z = s since ray z = 1)
    return s


@pytest.fixture(scope="module")
def plane_pair():
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    texture = cv2.resize(base, (1024, 1024), interpolation=cv2.INTER_CUBIC)
    texture = cv2.GaussianBlur(texture, (3, 3), 0)
    K = np.array([[500.0, 0, 200], [0, 500.0, 150], [0, 0, 1]])
    views = []
    for k, angle in enumerate(np.radians([0.0, 8.0])):
        centre = np.array([0.8 * np.sin(angle), -0.8 * np.cos(angle), 0.6])
        R, t = look_at(centre, np.zeros(3))
        views.append(dense.View(k + 1, f"{k}.png", K, R, t, 400, 300))
    images = [render_plane(v, texture, 0.6) for v in views]
    points = rng.uniform(-0.6, 0.6, (400, 3)) * [1, 1, 0]  # the whole textured plane
    return views, images, points


def test_rectified_sgbm_depth_matches_the_plane_in_both_views(plane_pair):
    views, images, points = plane_pair
    left, right = views
    if (left.R @ right.centre + left.t)[0] < 0:
        left, right = right, left
        images = images[::-1]
    rect = dense.rectify(left, right, points)
    assert rect is not None
    dl, dr = dense.match_pair(images[0], images[1], rect)
    for view, disparity, which in ((left, dl, 1), (right, dr, 2)):
        depth = dense.depth_in_view(view, disparity, rect, which)
        truth = true_depth(view)
        valid = depth > 0
        assert valid.mean() > 0.5, "most of the plane should be matched"
        signed = (depth[valid] - truth[valid]) / truth[valid]
        # No bias (a half-pixel or sign slip shows here first), SGBM's sub-pixel noise ~0.15 px of ~56 px.
        assert abs(np.median(signed)) < 5e-4
        assert np.median(np.abs(signed)) < 0.004
        assert np.percentile(np.abs(signed), 90) < 0.01


def test_normals_of_a_plane_face_the_camera(plane_pair):
    views, _, _ = plane_pair
    view = views[0]
    depth = true_depth(view).astype(np.float32)
    normals = dense.normals_from_depth(depth, view.K)
    inner = normals[5:-5, 5:-5].reshape(-1, 3)
    expected = view.R @ np.array([0, 0, 1.0])  # the plane's normal, camera frame, towards the camera (above)
    assert np.all(inner @ expected > 0.999)


def test_merge_and_trim():
    a = np.full((20, 20), 1.0, np.float32)
    b = np.full((20, 20), 1.005, np.float32)
    c = np.full((20, 20), 2.0, np.float32)
    merged = dense.merge_depths([a, b, c])
    assert np.allclose(merged, 1.0025, atol=1e-4)  # the outlier 2.0 is left out
    step = np.where(np.arange(20)[None, :] < 10, 1.0, 1.5).astype(np.float32).repeat(20, 0)
    trimmed = dense.trim_edges(step, radius=2)
    assert np.all(trimmed[:, 8:12] == 0) and np.all(trimmed[:, :7] == 1.0) and np.all(trimmed[:, 13:] == 1.5)


def test_the_cylinder_inside_a_box_bounds_its_circle_and_narrows_the_search(plane_pair):
    box = np.array([[-0.3, -0.3, -0.1], [0.3, 0.3, 0.5]])
    points = dense.box_cylinder(box)
    assert points.shape == (32, 3) and set(points[:, 2]) == {-0.1, 0.5}
    radius = np.linalg.norm(points[:, :2], axis=1)
    assert np.allclose(radius, 0.3 / np.cos(np.pi / 16))  # polygon round the circle, not inside it
    assert np.all(np.abs(points[:, :2]) <= 0.3 / np.cos(np.pi / 16) + 1e-12)
    views, _, _ = plane_pair
    left, right = views
    if (left.R @ right.centre + left.t)[0] < 0:
        left, right = right, left
    corners = dense.rectify(left, right, dense.box_corners(box))
    cylinder = dense.rectify(left, right, points)
    assert cylinder.num_disparities <= corners.num_disparities and cylinder.size[0] <= corners.size[0]
