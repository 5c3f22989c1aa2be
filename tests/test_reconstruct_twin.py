"""End to end on a rendered twin capture (~30 photos, two rings, 640 px): photos -> metric cloud -> traits.

Bars (issue 4, item 6): all photos registered, camera centres within 1 % of the ring radius after a
similarity alignment, scale within 1 %, dense cloud within 3 mm Chamfer and F-score >= 0.8 at 5 mm
against the true mesh surface the photos see, plant height from the cloud within a few per cent.
"""

import json

import pytest

pytestmark = pytest.mark.slow

MARKER_SIDE = 0.08  # at 640 px the sheet's 40 mm markers are ~15 px wide: too small to find reliably


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    pytest.importorskip("phenomvs.synth.photos")
    from phenomvs.cli import main
    from phenomvs.synth import make_twin
    from phenomvs.synth.photos import CaptureSpec, render_capture

    root = tmp_path_factory.mktemp("twin_capture")
    twin = make_twin(4, 1, n_points=20_000)
    render_capture(twin, root / "capture", CaptureSpec(n_photos=30, width=640, ring_count=2, marker_size=MARKER_SIDE))
    floor_z = json.loads((root / "capture" / "cameras.json").read_text())["floor_z"]
    status = main(["process", str(root / "capture" / "images"), "--out", str(root / "out"), "--quiet",
                   "--working-size", "640", "--dense-size", "640", "--marker-size-mm", str(MARKER_SIDE * 1000),
                   "--marker-height-mm", str(floor_z * 1000)])
    assert status == 0
    return root / "capture", root / "out"


def test_all_photos_register_and_cameras_match(processed):
    from phenomvs.reconstruct.twin_check import camera_accuracy

    capture, out = processed
    report = json.loads((out / "reconstruction" / "report.json").read_text())["summary"]
    assert report["photos_used"] == 30 and report["gravity"] == "markers" and report["scale_residual"] < 0.03
    cameras = camera_accuracy(out / "reconstruction" / "cameras.json", capture / "cameras.json")
    _assert_cameras_within_the_bars(report, cameras)  # all registered, 1 % of the radius, metric from the markers


def test_dense_cloud_against_the_true_mesh(processed):
    from phenomvs.cloud.io import read_cloud
    from phenomvs.reconstruct.twin_check import camera_accuracy, cloud_accuracy

    capture, out = processed
    cameras = camera_accuracy(out / "reconstruction" / "cameras.json", capture / "cameras.json")
    cloud = read_cloud(out / "reconstruction" / "cloud.ply")
    assert cloud.colors is not None
    accuracy = cloud_accuracy(cloud.points, cameras["transform"], capture / "mesh.ply", capture / "cameras.json")
    assert accuracy["chamfer"] < 0.003, accuracy
    assert accuracy["f_score_5mm"] >= 0.8, accuracy


def test_traits_from_the_reconstructed_cloud(processed):
    capture, out = processed
    truth = json.loads((capture / "truth.json").read_text())
    traits = json.loads((out / "traits.json").read_text())
    assert (out / "plant.ply").exists()
    for name in ("plant_height", "plant_width", "plant_depth"):
        assert traits[name] == pytest.approx(truth[name], rel=0.05), name


def _rerun(processed, tmp_path, start_stage: str, **changes):
    """The fixture's reconstruction rerun from ``start_stage`` with ``changes`` (sparse only: ``dense='none'``),
    on a copy of its folder, so the earlier stages' outputs are reused. Returns ``(summary, cameras accuracy)``."""
    import shutil

    from phenomvs.reconstruct import ReconstructOptions, reconstruct
    from phenomvs.reconstruct.twin_check import camera_accuracy

    capture, out = processed
    work = tmp_path / "rerun"
    shutil.copytree(out / "reconstruction", work)
    floor_z = json.loads((capture / "cameras.json").read_text())["floor_z"]
    options = ReconstructOptions(working_size=640, dense_size=640, marker_side=MARKER_SIDE, marker_height=floor_z,
                                 dense="none", start_stage=start_stage, **changes)
    result = reconstruct(capture / "images", work, options)
    return result.report["summary"], camera_accuracy(result.cameras_path, capture / "cameras.json")


def _assert_cameras_within_the_bars(summary: dict, cameras: dict) -> None:
    assert summary["registered"] == 30 and cameras["matched"] == 30, summary["unregistered"]
    assert cameras["max_error_over_radius"] < 0.01, cameras
    assert summary["metric"] and summary["scale_source"] == "markers"
    assert abs(cameras["scale"] - 1) < 0.01, cameras


def test_global_mapper_registers_every_photo(processed, tmp_path):
    summary, cameras = _rerun(processed, tmp_path, "mapping", mapper="global")
    _assert_cameras_within_the_bars(summary, cameras)


def test_sequential_matcher_registers_every_photo(processed, tmp_path):
    summary, cameras = _rerun(processed, tmp_path, "matching", matcher="sequential")
    assert summary["matcher"] == "sequential"
    _assert_cameras_within_the_bars(summary, cameras)
