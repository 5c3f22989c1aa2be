"""End to end on a rendered twin capture (~30 photos, two rings, 640 px): photos -> metric cloud -> traits.

Bars (issue 4, item 6): all photos registered, camera centres within 1 % of the ring radius after a
similarity alignment, scale within 1 %, dense cloud within 3 mm Chamfer and F-score >= 0.8 at 5 mm
against the true mesh surface the photos see, plant height from the cloud within a few per cent.
"""

import json

import pytest

pytestmark = pytest.mark.slow


def marker_side_and_floor(capture) -> tuple[float, float]:
    """The rendered capture's marker side and the height of the floor its markers lie on (m)."""
    rendered = json.loads((capture / "cameras.json").read_text())
    return rendered["spec"]["marker_size"], rendered["floor_z"]


@pytest.fixture(scope="module")
def processed(ring_twin, tmp_path_factory):
    from phenomvs.cli import main

    _, capture = ring_twin
    out = tmp_path_factory.mktemp("twin_capture") / "out"
    marker_side, floor_z = marker_side_and_floor(capture)
    status = main(["process", str(capture / "images"), "--out", str(out), "--quiet",
                   "--working-size", "640", "--dense-size", "640", "--marker-size-mm", str(marker_side * 1000),
                   "--marker-height-mm", str(floor_z * 1000)])
    assert status == 0
    return capture, out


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
    shown = _shown(accuracy | {"camera_max_error_over_radius": cameras["max_error_over_radius"]})
    assert accuracy["chamfer"] < 0.003, shown
    assert accuracy["f_score_5mm"] >= 0.8, shown


def test_the_cloud_measure_finds_the_true_surface_exact_and_a_shifted_one_off(processed):
    # The measure itself, on the capture's own mesh: points on the true surface (rays through every
    # third pixel; the reference is cast through every second) are exact; the same points 4 mm too
    # high are not; and half of them leave about half of the surface unseen.
    import numpy as np

    from phenomvs.reconstruct.twin_check import cloud_accuracy, visible_surface

    capture, _ = processed
    mesh, truth = capture / "mesh.ply", capture / "cameras.json"
    surface = visible_surface(mesh, truth, step=3)
    exact = cloud_accuracy(surface, np.eye(4), mesh, truth)
    assert exact["median_error"] < 1e-4 and exact["chamfer"] < 0.001 and exact["f_score_5mm"] > 0.99, _shown(exact)
    raised = cloud_accuracy(surface + [0.0, 0.0, 0.004], np.eye(4), mesh, truth)
    assert 0.001 < raised["median_error"] < 0.0045 and raised["precision_3mm"] < 0.8, _shown(raised)
    half = cloud_accuracy(surface[surface[:, 0] < np.median(surface[:, 0])], np.eye(4), mesh, truth)
    assert half["precision_5mm"] > 0.99 and 0.4 < half["recall_5mm"] < 0.65, _shown(half)


def _shown(accuracy: dict) -> str:
    """Every entry of an accuracy dict on one line (pytest shortens a dict it shows)."""
    return ", ".join(f"{k} {v:.5g}" if isinstance(v, float) else f"{k} {v}" for k, v in accuracy.items())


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
    marker_side, floor_z = marker_side_and_floor(capture)
    options = ReconstructOptions(working_size=640, dense_size=640, marker_side=marker_side, marker_height=floor_z,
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
