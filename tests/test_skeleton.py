"""Curve skeletons (phenomvs.skeleton) on synthetic tubes and on a twin's stem."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from phenomvs.skeleton import Skeleton, available_methods, skeletonize

RADIUS = 0.004  # tube radius, m: a tomato stem's


def _tube(axis: np.ndarray, n: int, rng: np.random.Generator, noise: float = 0.0005) -> np.ndarray:
    """n points (n, 3) on a tube of RADIUS round a polyline axis (K, 3), radial noise sigma ``noise`` m."""
    seg = np.linalg.norm(np.diff(axis, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    s = rng.uniform(0.0, arc[-1], n)
    k = np.clip(np.searchsorted(arc, s) - 1, 0, len(seg) - 1)
    t = (axis[k + 1] - axis[k]) / seg[k, None]
    centre = axis[k] + t * (s - arc[k])[:, None]
    ref = np.where(np.abs(t[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(t, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(t, u)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    r = RADIUS + rng.normal(0.0, noise, n)
    return centre + r[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)


def _helix() -> np.ndarray:
    u = np.linspace(0.0, 4.0 * np.pi, 2000)
    return np.column_stack([0.03 * np.cos(u), 0.03 * np.sin(u), 0.05 * u / (2.0 * np.pi)])


def _line(z0: float = 0.0, z1: float = 0.2) -> np.ndarray:
    return np.column_stack([np.zeros(300), np.zeros(300), np.linspace(z0, z1, 300)])


def _length(polyline: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).sum())


def _mean_distance(skeleton: Skeleton, axis: np.ndarray) -> float:
    """Mean distance (m) from points along the skeleton's edges to the true axis (K, 3)."""
    t = np.linspace(0.0, 1.0, 6)[:, None, None]
    a, b = skeleton.nodes[skeleton.edges[:, 0]], skeleton.nodes[skeleton.edges[:, 1]]
    samples = (a * (1.0 - t) + b * t).reshape(-1, 3)
    return float(cKDTree(axis).query(samples)[0].mean())


@pytest.fixture(scope="module")
def helix_points() -> np.ndarray:
    return _tube(_helix(), 8000, np.random.default_rng(0))


@pytest.fixture(scope="module")
def fork() -> tuple[np.ndarray, np.ndarray]:
    """Points of a Y: a 15 cm trunk and two 12 cm branches 0.6 rad off vertical; and the fork point."""
    rng = np.random.default_rng(1)
    trunk = _line(0.0, 0.15)
    top = trunk[-1]
    branches = [top + np.linspace(0.0, 0.12, 200)[:, None] * np.array([np.sin(a), 0.0, np.cos(a)]) for a in (0.6, -0.6)]
    pts = np.vstack([_tube(trunk, 4000, rng)] + [_tube(b, 3000, rng) for b in branches])
    return pts, top


@pytest.mark.parametrize("method", ["levelset", "l1medial"])
def test_helix_follows_axis_and_length(helix_points, method):
    axis = _helix()
    sk = skeletonize(helix_points, method)
    assert sk.components()[0] == 1
    assert _mean_distance(sk, axis) < 0.002
    assert sk.total_length == pytest.approx(_length(axis), rel=0.05)
    assert len(sk.junctions()) == 0


@pytest.mark.parametrize("method", ["levelset", "l1medial"])
def test_fork_has_one_junction_near_the_fork(fork, method):
    pts, top = fork
    sk = skeletonize(pts, method)
    junctions = sk.junctions()
    assert len(junctions) == 1
    assert sk.degree()[junctions[0]] == 3
    assert np.linalg.norm(sk.nodes[junctions[0]] - top) < 0.01
    assert len(sk.endpoints()) == 3


@pytest.mark.parametrize("method", ["levelset", "l1medial"])
def test_gap_is_bridged(method):
    pts = _tube(_line(), 6000, np.random.default_rng(2))
    pts = pts[(pts[:, 2] < 0.09) | (pts[:, 2] > 0.10)]  # a 1 cm hole right round the tube
    sk = skeletonize(pts, method)
    assert sk.components()[0] == 1
    assert sk.path_length(sk.longest_path(sk.root)) == pytest.approx(0.2, rel=0.05)


def test_uneven_density_levelset():
    rng = np.random.default_rng(3)
    pts = _tube(_line(), 20000, rng)
    pts = pts[rng.random(len(pts)) < np.where(pts[:, 2] < 0.1, 1.0, 0.1)]  # the top half 10x sparser
    sk = skeletonize(pts, "levelset")
    assert sk.components()[0] == 1
    assert len(sk.junctions()) == 0
    assert _mean_distance(sk, _line()) < 0.002
    assert sk.total_length == pytest.approx(0.2, rel=0.05)


def test_noise_outliers_do_not_branch():
    rng = np.random.default_rng(4)
    pts = _tube(_line(), 6000, rng, noise=0.001)
    outliers = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.2], (30, 3))
    sk = skeletonize(np.vstack([pts, outliers]), "levelset")
    assert len(sk.junctions()) == 0
    assert sk.total_length == pytest.approx(0.2, rel=0.05)


@pytest.fixture(scope="module")
def twin_stem():
    from phenomvs.synth import make_twin

    tw = make_twin(5, 0, 60_000)
    cloud = tw.cloud_in_model_frame()
    return cloud.points[cloud.fields["label"] == 1], tw.model.stem.axis


@pytest.mark.parametrize("method", ["levelset", "l1medial"])
def test_twin_stem_length(twin_stem, method):
    points, axis = twin_stem
    sk = skeletonize(points, method)
    path = sk.longest_path(sk.root)
    assert sk.nodes[path[0]][2] < 0.02  # the path starts at the base
    # The true stem: its axis from the soil to the shoot tip (hypocotyl + internodes + apex).
    assert sk.path_length(path) == pytest.approx(axis.length, rel=0.05)
    assert _mean_distance(sk, axis.points) < 0.003


def test_methods_by_name_and_unknown_name():
    assert {"levelset", "l1medial"} <= set(available_methods())
    with pytest.raises(ValueError, match="unknown skeleton method"):
        skeletonize(np.zeros((10, 3)), "medialaxis")


def test_skeleton_helpers_and_json():
    # A T: 0-1-2 along x, 1-3 up.
    sk = Skeleton(nodes=[[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 2]], edges=[[0, 1], [2, 1], [1, 3], [1, 0]], root=0)
    assert len(sk.edges) == 3  # the duplicate edge went
    assert sk.degree().tolist() == [1, 3, 1, 1]
    assert sk.total_length == pytest.approx(4.0)
    assert sk.path(0, 3).tolist() == [0, 1, 3]
    assert sk.longest_path(0).tolist() == [0, 1, 3]
    assert sk.path_length(sk.longest_path()) == pytest.approx(3.0)
    assert sk.adjacency()[1, 3] == pytest.approx(2.0)
    back = Skeleton.from_dict(json.loads(json.dumps(sk.as_dict())))
    assert np.array_equal(back.edges, sk.edges) and back.root == 0
    split = Skeleton(nodes=np.zeros((3, 3)) + np.arange(3)[:, None], edges=[[0, 1]])
    with pytest.raises(ValueError, match="not connected"):
        split.path(0, 2)
