"""The rig path against exact truth: the digital twin photographed by a 15-camera cabinet rig."""

from __future__ import annotations

import pytest

from phenomvs.cloud.io import read_cloud
from phenomvs.evaluate import cloud_distances
from phenomvs.rig.pipeline import RigOptions, reconstruct_rig
from phenomvs.synth.rig_capture import plant_surface_points


@pytest.fixture(scope="module")
def twin(rig_twin):
    return rig_twin[0]


@pytest.fixture(scope="module")
def capture(rig_twin):
    return rig_twin[1]


def test_capture_files(capture):
    names = sorted(p.name for p in capture.image_dir.iterdir())
    assert len(names) == 15 and names == sorted(p.name for p in capture.label_dir.iterdir())
    assert capture.rig_path.exists() and capture.mesh_path.exists()


def test_twin_chamfer(twin, capture, tmp_path):
    result = reconstruct_rig(capture.image_dir, capture.rig_path, tmp_path,
                             RigOptions(voxel=0.006, final_reach=0.5, traits=False, labels_dir=str(capture.label_dir)))
    rep = result.report
    assert rep["frame"]["ground"].startswith("the rig's world")  # the rig file says z is up, soil at 0
    assert not rep["pole"]["found"]  # the twin has no support pole
    cloud = read_cloud(result.plant_path)
    plant = cloud.points[cloud.points[:, 2] > 0.006]
    truth = plant_surface_points(twin.mesh, 100_000)
    d = cloud_distances(plant, truth, threshold=0.01)
    # Bars from measurements at these settings (240x320 px, 6 mm voxels; a reach of half a voxel so
    # that stems about a voxel thick survive): Chamfer 13.3 mm, recall (true surface within 1 cm of
    # the cloud) 0.93; a visual hull also fills the concave space between leaves, which the
    # precision side (0.69) pays for.
    assert d.chamfer < 0.018
    assert d.recall > 0.88
    assert d.precision > 0.6
    # Projected back, the cloud covers the labelled plant pixels (measured recall 0.94, stems 0.99);
    # IoU 0.65 at this coarse size, where a 6 mm voxel is two pixels wide.
    mean = rep["evaluate"]["plant_without_pole"]["mean"]
    assert mean["recall"] > 0.9 and mean["stem_coverage"] > 0.9 and mean["iou"] > 0.58
    # Extent: the plant's true height; measured 2.3 cm short (the shoot apex, thinner than a pixel
    # of these 240x320 photos, is carved away).
    assert -0.035 < plant[:, 2].max() - twin.truth["plant_height"] < 0.01


@pytest.mark.slow
def test_twin_traits(twin, capture, tmp_path):
    result = reconstruct_rig(capture.image_dir, capture.rig_path, tmp_path, RigOptions(voxel=0.006, final_reach=0.5))
    traits = result.report["traits"]
    for key in ("plant_height", "plant_width", "plant_depth"):
        assert traits[key] == pytest.approx(twin.truth[key], rel=0.08), key


def test_cli_reconstruct(capture, tmp_path, capsys):
    from phenomvs.cli import main

    out = tmp_path / "out"
    code = main(["rig", "reconstruct", str(capture.image_dir), "--rig", str(capture.rig_path), "--out", str(out),
                 "--voxel-mm", "10", "--no-traits", "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert "points, voxel 10 mm, 15 photos" in text and "pole: none" in text
    for name in ("cloud.ply", "plant.ply", "rig.yaml", "report.json"):
        assert (out / name).exists()
    # A photo the rig does not know fails cleanly, naming it.
    import shutil

    shutil.copy(capture.image_dir / "cam00.png", tmp_path / "extra.png")
    photos = tmp_path / "photos"
    shutil.copytree(capture.image_dir, photos)
    shutil.copy(tmp_path / "extra.png", photos / "extra.png")
    assert main(["rig", "reconstruct", str(photos), "--rig", str(capture.rig_path), "--out", str(out), "--quiet"]) == 1
    assert "no camera for photo extra.png" in capsys.readouterr().err
