"""Registration of one cloud onto another: known transforms recovered, pairs exact, failures reported."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phenomvs.cloud import PointCloud
from phenomvs.cloud.io import read_cloud, write_cloud
from phenomvs.cloud.register import (
    RegistrationError,
    fit_pairs,
    read_pairs,
    register_clouds,
    rotation_angle_deg,
    write_pairs,
)
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.labels import LABEL_FIELD
from phenomvs.settings import data_dir
from phenomvs.synth import make_twin


def random_rigid(seed: int, spread: float = 0.3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    transform = np.eye(4)
    transform[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    transform[:3, 3] = rng.normal(0.0, spread, 3)
    return transform


def move(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def pose_errors(estimate: np.ndarray, truth: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """Rotation error (deg) and the displacement error (m) at the cloud's centroid, where a
    translation error means something whatever the frame's origin."""
    rotation = rotation_angle_deg(estimate[:3, :3] @ truth[:3, :3].T)
    centre = points.mean(axis=0)
    return rotation, float(np.linalg.norm(move(estimate, centre[None])[0] - move(truth, centre[None])[0]))


@pytest.fixture(scope="module")
def twin_points():
    twin = make_twin(3, 7, 24_000)
    return twin.cloud.points, twin.cloud.fields[LABEL_FIELD]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_twin_known_transform_recovered(twin_points, seed):
    points, _ = twin_points
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(points))
    truth = random_rigid(seed)
    # Two different samplings of the same plant, both noisy, so no point has an exact partner.
    source = points[order[:12_000]] + rng.normal(0, 0.0005, (12_000, 3))
    target = move(truth, points[order[12_000:]] + rng.normal(0, 0.0005, (len(points) - 12_000, 3)))
    registration = register_clouds(source, target)
    rotation, translation = pose_errors(registration.transform, truth, source)
    assert registration.method == "fpfh-ransac+icp"
    assert rotation < 1.0 and translation < 0.002
    assert registration.fitness > 0.9
    assert registration.inlier_rmse < 0.5 * registration.threshold


def test_registration_is_deterministic(twin_points):
    points, _ = twin_points
    truth = random_rigid(5)
    first = register_clouds(points[::2], move(truth, points[1::2]))
    second = register_clouds(points[::2], move(truth, points[1::2]))
    # Same RANSAC draws; only the summation order of Open3D's threads differs (last bits).
    np.testing.assert_allclose(first.transform, second.transform, atol=1e-9)
    assert first.fitness == pytest.approx(second.fitness, abs=1e-6)


def test_partial_overlap_recovered(twin_points):
    """Source and target each miss a different side of the plant (two captures)."""
    points, _ = twin_points
    centre = points.mean(axis=0)
    source = points[points[:, 0] < centre[0] + 0.1]
    target_part = points[points[:, 0] > centre[0] - 0.1]
    truth = random_rigid(9)
    registration = register_clouds(source, move(truth, target_part))
    rotation, translation = pose_errors(registration.transform, truth, source)
    assert rotation < 1.0 and translation < 0.002


@pytest.mark.realdata
def test_real_cloud_known_transform_recovered():
    path = data_dir() / "tomato_organ_clouds" / "instances_and_traits_20230501_p7" / "31_plant_5_pc.pcd"
    if not path.exists():
        pytest.skip(f"real cloud {path.name} not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    cloud = read_cloud(path)
    points = cloud.points[cloud.finite_mask()]  # greenhouse map frame: tens of metres from the origin
    rng = np.random.default_rng(4)
    for seed in (11, 12):
        truth = random_rigid(seed, spread=1.0)
        target = move(truth, points + rng.normal(0, 0.001, points.shape))
        registration = register_clouds(points, target)
        rotation, translation = pose_errors(registration.transform, truth, points)
        assert rotation < 1.0 and translation < 0.002, (seed, rotation, translation)


def test_pairs_exact_on_noise_free_pairs():
    rng = np.random.default_rng(0)
    truth = random_rigid(21)
    source = rng.uniform(-0.2, 0.2, (5, 3))
    pairs = np.stack([source, move(truth, source)], axis=1)
    np.testing.assert_allclose(fit_pairs(pairs), truth, atol=1e-12)
    similarity = truth.copy()
    similarity[:3, :3] *= 1.7
    scaled = np.stack([source, move(similarity, source)], axis=1)
    np.testing.assert_allclose(fit_pairs(scaled, with_scale=True), similarity, atol=1e-12)
    np.testing.assert_allclose(fit_pairs(scaled.reshape(-1, 6), with_scale=True), similarity, atol=1e-12)


def test_pairs_path_with_icp(twin_points):
    points, _ = twin_points
    truth = random_rigid(31)
    target = move(truth, points)
    picks = np.random.default_rng(1).choice(len(points), 4, replace=False)
    # Pairs clicked by hand are a few millimetres off; ICP then brings the clouds together.
    pairs = np.stack([points[picks] + np.random.default_rng(2).normal(0, 0.003, (4, 3)), target[picks]], axis=1)
    registration = register_clouds(points, target, pairs=pairs)
    rotation, translation = pose_errors(registration.transform, truth, points)
    assert registration.method == "pairs+icp"
    assert rotation < 0.2 and translation < 0.0005
    assert registration.pairs_rmse < 0.01
    exact = register_clouds(points, target, pairs=np.stack([points[picks], target[picks]], axis=1), icp=False)
    np.testing.assert_allclose(exact.transform, truth, atol=1e-9)
    assert exact.method == "pairs" and exact.fitness > 0.99


def _sphere(n, radius, rng):
    points = rng.normal(size=(n, 3))
    return radius * points / np.linalg.norm(points, axis=1, keepdims=True)


def _box_surface(n, half, rng):
    points = rng.uniform(-half, half, (n, 3))
    face = rng.integers(0, 3, n)
    points[np.arange(n), face] = np.sign(points[np.arange(n), face]) * half
    return points


def test_unrelated_clouds_are_reported(twin_points):
    rng = np.random.default_rng(3)
    points, labels = twin_points
    plant = points[labels > 0]
    for source, target in [(_sphere(4000, 0.05, rng), _box_surface(4000, 0.05, rng)),
                           (plant, _box_surface(6000, 0.3, rng))]:
        with pytest.raises(RegistrationError, match="--pairs"):
            register_clouds(source, target)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(EmptyCloudError):
        register_clouds(np.zeros((0, 3)), rng.normal(size=(100, 3)))
    with pytest.raises(EmptyCloudError):
        register_clouds(np.full((100, 3), np.nan), rng.normal(size=(100, 3)))
    with pytest.raises(PhenoMVSError, match="at least 3"):
        register_clouds(rng.normal(size=(100, 3)), rng.normal(size=(100, 3)), pairs=np.zeros((2, 6)))
    line = np.stack([np.linspace(0, 1, 4)] * 3, axis=1)
    with pytest.raises(PhenoMVSError, match="one line"):
        fit_pairs(np.stack([line, line], axis=1))


def test_pair_file_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    pairs = rng.normal(size=(4, 2, 3))
    np.testing.assert_allclose(read_pairs(write_pairs(tmp_path / "p.txt", pairs)), pairs, rtol=1e-8)
    csv = tmp_path / "p.csv"
    csv.write_text("x_src,y_src,z_src,x_dst,y_dst,z_dst\n" + "\n".join(",".join(map(str, r)) for r in
                                                                        pairs.reshape(-1, 6)) + "  # last\n")
    np.testing.assert_allclose(read_pairs(csv), pairs)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4 5 6\n1 2 3 4 5\n")
    with pytest.raises(PhenoMVSError, match="bad.txt:2: expected six numbers"):
        read_pairs(bad)
    bad.write_text("1 2 3 4 5 6\n7 8 9 1 2 3\n")
    with pytest.raises(PhenoMVSError, match="at least 3"):
        read_pairs(bad)
    with pytest.raises(PhenoMVSError, match="cannot read"):
        read_pairs(tmp_path / "missing.txt")


def _run(*args):
    return subprocess.run([sys.executable, "-m", "phenomvs", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_align_cli(twin_points, tmp_path):
    points, _ = twin_points
    truth = random_rigid(41)
    write_cloud(tmp_path / "a.ply", PointCloud(points[::2]))
    write_cloud(tmp_path / "b.ply", PointCloud(move(truth, points[1::2])))
    proc = _run("align", tmp_path / "a.ply", tmp_path / "b.ply", "--json", "--out", tmp_path / "moved.ply")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    rotation, translation = pose_errors(np.array(result["transform"]), truth, points)
    assert rotation < 1.0 and translation < 0.002 and result["fitness"] > 0.9
    moved = read_cloud(tmp_path / "moved.ply").points
    np.testing.assert_allclose(moved, move(truth, points[::2]), atol=0.003)

    picks = [10, 2000, 4000, 9000]
    write_pairs(tmp_path / "pairs.txt", np.stack([points[::2][picks], move(truth, points[::2][picks])], axis=1))
    proc = _run("align", tmp_path / "a.ply", tmp_path / "b.ply", "--pairs", tmp_path / "pairs.txt")
    assert proc.returncode == 0, proc.stderr
    assert "pairs+icp" in proc.stdout and "fitness" in proc.stdout and "transform" in proc.stdout

    write_cloud(tmp_path / "box.ply", PointCloud(_box_surface(4000, 0.3, np.random.default_rng(0))))
    proc = _run("align", tmp_path / "a.ply", tmp_path / "box.ply")
    assert proc.returncode == 1 and "registration failed" in proc.stderr and "--pairs" in proc.stderr
