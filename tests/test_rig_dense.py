"""The dense stage on rig photos (phenomvs.rig.dense): SGBM + fusion with the given poses, the hull as a mask."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from phenomvs.cloud.io import read_cloud
from phenomvs.evaluate import cloud_distances
from phenomvs.rig.dense import DenseView, in_grid, occupancy, silhouette_coverage, write_workspace
from phenomvs.rig.model import Camera, look_at
from phenomvs.rig.pipeline import RigOptions, reconstruct_rig
from phenomvs.synth.rig_capture import plant_surface_points


def _camera(width=40, height=30) -> Camera:
    R, t = look_at((0.0, -1.0, 0.0), (0.0, 0.0, 0.0))
    return Camera(name="cam", width=width, height=height, fx=50.0, fy=50.0, cx=width / 2, cy=height / 2,
                  rotation=R, translation=t)


def test_fusion_keeps_every_pixel_once_normals_are_planar(tmp_path):
    """pycolmap 4.2.1 writes normal maps pixel by pixel, COLMAP's fusion reads them plane by plane: written as
    the dense stage writes them every pixel of a plane fuses (written as they are, one in three did: 12800 of
    38400)."""
    import pycolmap

    from phenomvs.reconstruct.dense import normals_from_depth, write_normal_map
    from phenomvs.reconstruct.fusion import fuse

    cam = _camera()
    view = DenseView("cam", cam, np.full((30, 40, 3), 128, np.uint8), np.ones((30, 40), bool))
    write_workspace(tmp_path, [view], np.zeros((1, 3)), None, voxel=0.01)
    depth = np.full((30, 40), 1.0, np.float32)
    normals = normals_from_depth(depth, cam.K)
    depth[np.all(normals == 0, axis=-1)] = 0
    pycolmap.DepthMap.from_array(depth, 0.5, 1.5).write(str(tmp_path / "stereo/depth_maps/cam.png.geometric.bin"))
    write_normal_map(tmp_path / "stereo/normal_maps/cam.png.geometric.bin", normals)
    (tmp_path / "stereo" / "fusion.cfg").write_text("cam.png\n")
    cloud = fuse(tmp_path, min_pixels=1)
    assert len(cloud.points) == int((depth > 0).sum())
    assert np.allclose(cloud.points[:, 1], 0.0, atol=1e-3)  # the plane at depth 1 m in front of y = -1


def test_hull_grid_and_coverage():
    centres = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    grid, origin = occupancy(centres, 0.01, grow=1)
    inside = in_grid(np.array([[0.0, 0.0, 0.0], [0.02, 0.01, 0.0], [0.035, 0.0, 0.0]]), grid, origin, 0.01)
    assert inside.tolist() == [True, True, False]  # one voxel of growth, not two
    cam = _camera()
    sil = np.zeros((30, 40), bool)
    sil[10:20, 15:25] = True
    view = DenseView("cam", cam, np.zeros((30, 40, 3), np.uint8), sil)
    assert silhouette_coverage(np.zeros((1, 3)), [view], 0.01) < 0.1
    xs, zs = np.meshgrid(np.linspace(-0.1, 0.1, 30), np.linspace(-0.1, 0.1, 30))
    plane = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], axis=1)
    assert silhouette_coverage(plane, [view], 0.01) == 1.0


def test_cli_flag():
    from phenomvs.cli.rig import add_reconstruct_arguments, options_from_args

    parser = argparse.ArgumentParser()
    add_reconstruct_arguments(parser)
    args = parser.parse_args(["photos", "--rig", "rig.yaml", "--out", "out", "--dense"])
    assert options_from_args(args).dense
    assert not options_from_args(parser.parse_args(["photos", "--rig", "rig.yaml", "--out", "out"])).dense


@pytest.fixture(scope="module")
def twin(rig_twin):
    return rig_twin[0]


@pytest.fixture(scope="module")
def capture(rig_twin):
    return rig_twin[1]


def _plant_distances(path, truth, voxel):
    points = read_cloud(path).points
    return cloud_distances(points[points[:, 2] > voxel], truth, threshold=0.005)  # soil and pot are not plant


def test_twin_dense_stage(twin, capture, tmp_path):
    truth = plant_surface_points(twin.mesh, 100_000)
    voxel = 0.006
    base = dict(voxel=voxel, traits=False, labels_dir=str(capture.label_dir))
    hull = reconstruct_rig(capture.image_dir, capture.rig_path, tmp_path / "hull", RigOptions(**base))
    result = reconstruct_rig(capture.image_dir, capture.rig_path, tmp_path / "dense", RigOptions(**base, dense=True))
    rep = result.report
    assert "dense" in rep["seconds"] and "dense" not in hull.report
    dense = rep["dense"]
    # Measured at these settings (240x320 px, 6 mm): 10 pairs (the rings' vertical neighbours, 20 degrees
    # apart; within a ring the cameras are 72 degrees apart), depth on 2.7 % of the pixels of all 15 views,
    # 27k of the hull's 100k voxels seen through, ~8500 fused points, ~7100 inside the hull.
    assert dense["matching"]["pairs"] >= 8 and dense["matching"]["images_with_depth"] >= 12
    assert dense["carved"]["seen_through_voxels"] > 10_000
    assert dense["fused_points"] > 3000 and 0 < dense["points"] <= dense["fused_points"]
    assert dense["used"] and dense["output"] == "carved" and dense["cloud"].startswith("dense")
    assert dense["carved"]["silhouette_coverage"] > 0.9  # measured 0.96: little of the plant carved away
    assert (tmp_path / "dense" / "dense.ply").exists()
    # The hull less what the depth maps see through, against the hull (plant above the soil, 5 mm):
    # Chamfer 12.2 mm against 13.3, precision 0.604 against 0.530, recall 0.754 against 0.842, F 0.671
    # against 0.650 (precision @10 mm 0.766 against 0.692); projection IoU 0.641 against 0.646.
    d_hull = _plant_distances(hull.plant_path, truth, voxel)
    d_dense = _plant_distances(result.plant_path, truth, voxel)
    assert d_dense.precision > d_hull.precision + 0.04
    assert d_dense.chamfer < d_hull.chamfer
    assert d_dense.recall > 0.68 and d_dense.f_score > d_hull.f_score - 0.01
    assert rep["evaluate"]["plant_without_pole"]["mean"]["iou"] > 0.58

    # The fused points alone cover about half of the silhouettes (measured 0.54: the twin's leaves are
    # flat-shaded, SGBM matches them sparsely), below the 0.8 asked: the hull is kept, and the report says why.
    fused = reconstruct_rig(capture.image_dir, capture.rig_path, tmp_path / "fused",
                            RigOptions(**base, dense=True, dense_output="fused"))
    fd = fused.report["dense"]
    assert not fd["used"] and fd["cloud"].startswith("visual hull kept") and fd["silhouette_coverage"] < 0.8
    assert len(read_cloud(fused.cloud_path).points) == len(read_cloud(hull.cloud_path).points)
