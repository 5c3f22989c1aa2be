"""Pair selection for ring captures, triangulation, marker scale and the gravity frame (pure numpy)."""

import numpy as np
import pytest

from phenomvs.reconstruct.matching import choose_matcher, closure_pairs, exhaustive_pairs, ring_pairs
from phenomvs.reconstruct.scale import fit_plane, gravity_frame, look_at_point, scale_from_sides, triangulate_rays
from phenomvs.reconstruct.twin_check import umeyama


def test_ring_pairs_close_the_ring_and_join_the_rings():
    upper = [f"upper/{i:03d}.jpg" for i in range(24)]
    lower = [f"lower/{i:03d}.jpg" for i in range(24)]
    pairs = set(ring_pairs([upper, lower], overlap=3, cross=1))
    assert ("upper/000.jpg", "upper/023.jpg") in pairs  # loop closure
    assert ("upper/000.jpg", "upper/003.jpg") in pairs and ("upper/000.jpg", "upper/004.jpg") not in pairs
    assert ("lower/010.jpg", "upper/010.jpg") in pairs and ("lower/010.jpg", "upper/011.jpg") in pairs
    assert ("lower/010.jpg", "upper/013.jpg") not in pairs
    assert len(pairs) == 2 * 24 * 3 + 24 * 3
    assert len(pairs) < len(exhaustive_pairs(upper + lower)) / 5
    assert choose_matcher(11) == "exhaustive" and choose_matcher(100) == "ring"
    assert choose_matcher(100, "exhaustive") == "exhaustive"


def test_closure_pairs_join_each_rings_end_to_its_start():
    upper = [f"upper/{i:03d}.jpg" for i in range(24)]
    lower = [f"lower/{i:03d}.jpg" for i in range(24)]
    pairs = closure_pairs([upper, lower], overlap=3)
    assert ("upper/000.jpg", "upper/023.jpg") in pairs and ("upper/002.jpg", "upper/023.jpg") in pairs
    assert ("upper/000.jpg", "upper/021.jpg") in pairs and ("upper/003.jpg", "upper/023.jpg") not in pairs
    assert all(a.split("/")[0] == b.split("/")[0] for a, b in pairs)  # within a ring only
    assert len(pairs) == 2 * (3 + 2 + 1) and set(pairs) <= set(ring_pairs([upper, lower], overlap=3))


def test_triangulate_rays_and_look_at_point():
    rng = np.random.default_rng(0)
    target = np.array([0.1, -0.2, 0.3])
    centres = rng.normal(size=(6, 3)) * 2
    directions = target - centres
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    assert np.allclose(triangulate_rays(centres, directions), target, atol=1e-9)
    assert np.allclose(look_at_point(centres, directions * 3), target, atol=1e-9)


def test_marker_scale_and_ground_frame():
    rng = np.random.default_rng(1)
    side = 0.04
    model_scale = 0.25  # model units per metre: the reconstruction's arbitrary gauge
    tilt = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(tilt) < 0:
        tilt[:, 0] *= -1
    square = np.array([[0, 0, 0], [side, 0, 0], [side, side, 0], [0, side, 0.0]])
    corners = {}
    for k in range(4):
        world = square + [0.2 * np.cos(k), 0.2 * np.sin(k), 0]
        model = (world @ tilt.T) * model_scale + [1, 2, 3] + rng.normal(0, 1e-5, (4, 3))
        corners[k] = (model, 5)
    scale, residual = scale_from_sides(corners, side)
    assert scale == pytest.approx(1 / model_scale, rel=2e-3)
    assert residual < 0.005
    points = np.concatenate([c for c, _ in corners.values()])
    centroid, normal, rms = fit_plane(points)
    up = tilt @ [0, 0, 1.0]
    assert abs(normal @ up) == pytest.approx(1, abs=1e-3) and rms < 1e-4
    T = gravity_frame(up, centroid, scale, np.array([1.0, 0, 0]))
    moved = points @ T[:3, :3].T + T[:3, 3]
    assert np.abs(moved[:, 2]).max() < 1e-3  # markers on z = 0
    assert np.linalg.norm(moved[0] - moved[1]) == pytest.approx(side, rel=3e-3)  # metres


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(20, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(R) < 0:
        R[:, 0] *= -1
    dst = 2.5 * src @ R.T + [1, 2, 3]
    s, R_est, t = umeyama(src, dst)
    assert s == pytest.approx(2.5) and np.allclose(R_est, R) and np.allclose(t, [1, 2, 3])
