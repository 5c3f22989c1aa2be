"""Photo captures of the digital twin: files, EXIF, camera conventions, masks, markers, texture, determinism."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from phenomvs.cloud.io import read_mesh
from phenomvs.errors import PhenoMVSError
from phenomvs.labels import Organ
from phenomvs.markers import detect_markers
from phenomvs.synth import make_twin
from phenomvs.synth.photos import CaptureSpec, read_cameras, read_markers, render_capture

EXIF_IFD = 0x8769


@pytest.fixture(scope="module")
def twin():
    return make_twin(3, 5, n_points=2000)


@pytest.fixture(scope="module")
def capture(twin, tmp_path_factory):
    """24 photos at 640 px on one ring, 15 degrees apart.

    Markers of 80 mm: at 640 px they are as many pixels wide as 32 mm markers at 1600 px.
    """
    spec = CaptureSpec(n_photos=24, width=640, ring_count=1, seed=3, marker_size=0.08)
    return render_capture(twin, tmp_path_factory.mktemp("capture"), spec), spec


def _gray(capture, camera):
    return cv2.imread(str(capture.image_path(camera)), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)


def test_files_and_exif(capture):
    capture, spec = capture
    assert len(capture.cameras) == 24
    names = sorted(p.relative_to(capture.images_dir).as_posix() for p in capture.images_dir.rglob("*.jpg"))
    assert names == sorted(c.name for c in capture.cameras) and names[0] == "ring0_000.jpg"
    for camera in capture.cameras[:3]:
        image = Image.open(capture.image_path(camera))
        assert image.size == (640, 480) and image.format == "JPEG"
        exif = image.getexif()
        assert exif[0x010F] == spec.make and exif[0x0110] == spec.model
        ifd = exif.get_ifd(EXIF_IFD)
        assert (ifd[0xA002], ifd[0xA003]) == (640, 480)
        # Both EXIF readings give fx: COLMAP's 35 mm rule and focal length (mm) x focal-plane resolution (px/mm).
        assert ifd[0xA405] / 35.0 * 640 == pytest.approx(camera.fx, rel=1e-9)
        assert float(ifd[0x920A]) * float(ifd[0xA20E]) / 10.0 == pytest.approx(camera.fx, rel=1e-3)
        assert ifd[0xA210] == 3
        assert (camera.cx, camera.cy) == (320.0, 240.0)
        mask = Image.open(capture.masks_dir / f"{camera.name}.png")
        assert mask.size == (640, 480)
    truth = json.loads(capture.truth_path.read_text())
    assert truth["schema"] == "phenomvs.traits/1" and truth["twin"]["stage"] == 3
    mesh = read_mesh(capture.mesh_path)
    assert "label" in mesh.face_fields and (mesh.face_fields["label"] == Organ.LEAF).any()
    assert read_cameras(capture.cameras_path)[5].name == capture.cameras[5].name


def test_poses_are_rotations_looking_at_the_plant(capture, twin):
    capture, spec = capture
    cameras = read_cameras(capture.cameras_path)
    data = json.loads(capture.cameras_path.read_text())
    plant = twin.mesh.vertices[np.unique(twin.mesh.triangles[twin.mesh.face_fields["label"] > 0])]
    middle = np.array([*data["plant_axis"], 0.5 * plant[:, 2].max()])
    for camera, item in zip(cameras, data["images"]):
        assert np.allclose(camera.R @ camera.R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(camera.R) == pytest.approx(1.0, abs=1e-9)
        assert np.allclose(-camera.R.T @ camera.t, item["centre"], atol=1e-9)
        # Image y points down: world up (z) projects upwards on the image.
        assert camera.R[1] @ [0, 0, 1] < 0
        pixel, depth = camera.project(middle[None, :])
        assert depth[0] > 0 and abs(pixel[0, 0] - 320) < 120 and abs(pixel[0, 1] - 240) < 200
    # One ring round the plant: azimuths cover the circle, about 15 degrees apart.
    centres = np.array([c.centre for c in cameras])
    azimuth = np.sort(np.degrees(np.arctan2(centres[:, 1] - middle[1], centres[:, 0] - middle[0])))
    gaps = np.diff(np.concatenate([azimuth, azimuth[:1] + 360]))
    assert gaps.max() < 25 and gaps.min() > 5


def _raster(camera, vertices, triangles):
    """Where the triangles project (no occlusion), drawn by OpenCV at 1/8 px: independent of the ray caster."""
    pixels, depth = camera.project(vertices)
    shift = 3
    canvas = np.zeros((camera.height, camera.width), np.uint8)
    # COLMAP pixel centres at +0.5: OpenCV's pixel (i, j) is COLMAP's (i + 0.5, j + 0.5).
    fixed = np.rint((pixels - 0.5) * (1 << shift)).astype(np.int32)
    front = (depth[triangles] > 0).all(axis=1)
    cv2.fillPoly(canvas, list(fixed[triangles[front]]), 255, lineType=cv2.LINE_8, shift=shift)
    return canvas > 0


def test_plant_mask_matches_projected_mesh(capture, twin):
    capture, _ = capture
    mesh = twin.mesh
    labels = mesh.face_fields["label"]
    plant_faces = mesh.triangles[labels > 0]
    # Nothing but the plant itself can hide plant above the pot's rim from cameras above the rim.
    rim = mesh.vertices[np.unique(mesh.triangles[labels == Organ.BACKGROUND])][:, 2].max()
    high_faces = plant_faces[(mesh.vertices[plant_faces][:, :, 2] > rim + 1e-3).all(axis=1)]
    for camera in capture.cameras[::6]:
        assert camera.centre[2] > rim
        mask = np.asarray(Image.open(capture.masks_dir / f"{camera.name}.png")) > 0
        projected = _raster(camera, mesh.vertices, plant_faces)
        high = _raster(camera, mesh.vertices, high_faces)
        assert mask.sum() > 0.01 * mask.size  # the plant is in the picture
        # The mask is where the plant is seen: inside its projection (OpenCV fills every pixel a polygon touches,
        # so the projection is the wider), and all the plant above the rim lies within a pixel of the mask.
        inside = (mask & projected).sum() / mask.sum()
        near_mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        seen = (near_mask & high).sum() / high.sum()
        assert inside > 0.99, inside
        assert seen > 0.98, seen
        # A camera off by one pixel would already agree visibly worse on the plant's thin parts.
        for shift in (-1, 1):
            assert (mask & np.roll(projected, shift, axis=1)).sum() / mask.sum() < inside - 0.015
            assert (mask & np.roll(projected, shift, axis=0)).sum() / mask.sum() < inside - 0.015


def test_markers_detected_with_small_corner_error(capture):
    capture, _ = capture
    side, corners = read_markers(capture.markers_path)
    assert side == pytest.approx(0.08) and len(corners) == 8
    data = json.loads(capture.markers_path.read_text())
    assert data["dictionary"] == "DICT_4X4_50" and data["plane_z"] == pytest.approx(capture.floor_z)
    for quad in corners.values():  # squares of the given side, flat on the floor
        assert np.allclose(np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1), side)
        assert np.allclose(quad[:, 2], capture.floor_z)
    with_markers, errors, visible, detected = 0, [], 0, 0
    for camera in capture.cameras:
        found = detect_markers(_gray(capture, camera))
        assert set(found) <= set(corners)  # no false ids
        with_markers += bool(found)
        for marker_id in camera.markers_visible:
            projected, _ = camera.project(corners[marker_id])
            if np.linalg.norm(np.roll(projected, -1, axis=0) - projected, axis=1).min() < 12:
                continue  # too foreshortened for 2-pixel cells: no detector reads it
            visible += 1
            if marker_id in found:
                detected += 1
                errors.append(np.linalg.norm(found[marker_id] - projected, axis=1))
    errors = np.concatenate(errors)
    assert with_markers >= 0.8 * len(capture.cameras)
    assert detected >= 0.8 * visible
    assert errors.mean() < 0.5 and np.median(errors) < 0.3, (errors.mean(), np.median(errors))


def test_texture_gives_sift_features_and_matches(capture):
    capture, _ = capture
    sift = cv2.SIFT_create()
    matcher = cv2.BFMatcher()
    features = [sift.detectAndCompute(_gray(capture, camera), None) for camera in capture.cameras[:4]]
    for keypoints, _ in features:
        assert len(keypoints) > 1000
    for (_, a), (_, b) in zip(features, features[1:]):
        pairs = matcher.knnMatch(a, b, k=2)
        good = [m for m, n in pairs if m.distance < 0.8 * n.distance]
        assert len(good) > 200


def test_deterministic_per_seed(twin, tmp_path):
    spec = CaptureSpec(n_photos=2, width=240, ring_count=2, seed=9)
    first = render_capture(twin, tmp_path / "a", spec)
    again = render_capture(twin, tmp_path / "b", spec)
    other = render_capture(twin, tmp_path / "c", CaptureSpec(n_photos=2, width=240, ring_count=2, seed=10))
    assert [c.name for c in first.cameras] == ["lower/ring0_000.jpg", "upper/ring1_000.jpg"]
    for a, b, c in zip(first.cameras, again.cameras, other.cameras):
        assert (first.image_path(a)).read_bytes() == (again.image_path(b)).read_bytes()
        assert not np.allclose(a.centre, c.centre)
    assert first.cameras_path.read_text() == again.cameras_path.read_text()
    assert first.markers_path.read_text() == again.markers_path.read_text()


@pytest.mark.parametrize("spec, message", [
    (CaptureSpec(n_photos=0), "at least one photo"),
    (CaptureSpec(width=100), "too small"),
    (CaptureSpec(rings=()), "rings is empty"),
    (CaptureSpec(rings=((0.0, 0.5),)), "radius > 0"),
    (CaptureSpec(marker_ids=(1, 2)), "at least 4 markers"),
    (CaptureSpec(marker_ids=(1, 2, 3, 99)), "distinct ids"),
    (CaptureSpec(ring_count=3), "ring_count"),
    (CaptureSpec(n_photos=1, ring_count=2), "cannot fill"),
    (CaptureSpec(supersample=9), "supersample"),
])
def test_bad_specs(twin, tmp_path, spec, message):
    with pytest.raises(PhenoMVSError, match=message):
        render_capture(twin, tmp_path, spec)


def test_explicit_rings_and_no_markers(twin, tmp_path):
    spec = CaptureSpec(n_photos=3, width=240, rings=((0.6, 0.4, 0.15),), marker_ids=(), masks=False, jitter=0.0)
    capture = render_capture(twin, tmp_path, spec)
    assert capture.masks_dir is None and not (tmp_path / "masks").exists()
    for camera in capture.cameras:
        assert np.hypot(*camera.centre[:2]) == pytest.approx(0.6, abs=0.06)  # about the plant's axis
        assert camera.centre[2] == pytest.approx(0.4)
        assert camera.markers_visible == ()
    assert json.loads(capture.markers_path.read_text())["markers"] == {}


def _cli(*args):
    """Run the installed ``phenomvs`` command (the venv's console script), as a user does."""
    script = Path(sys.executable).with_name("phenomvs")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "phenomvs"]
    return subprocess.run([*command, *map(str, args)], capture_output=True, text=True, timeout=300)


def test_cli_synth_photos(tmp_path):
    proc = _cli("synth", tmp_path, "--stage", "2", "--seed", "4", "--photos", "--points", "2000",
                "--photo-count", "4", "--photo-width", "240", "--rings", "2")
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "plant_000_photos"
    assert (tmp_path / "plant_000.ply").exists()  # the cloud is still written beside the photos
    for name in ("cameras.json", "markers.json", "mesh.ply", "truth.json"):
        assert (folder / name).exists()
    assert len(list((folder / "images" / "upper").glob("*.jpg"))) == 2
    assert len(list((folder / "images" / "lower").glob("*.jpg"))) == 2
    cameras = json.loads((folder / "cameras.json").read_text())["images"]
    assert {c["group"] for c in cameras} == {"upper", "lower"} and cameras[0]["width"] == 240
    only = _cli("synth", tmp_path / "only", "--photos-only", "--photo-count", "2", "--photo-width", "240",
                "--markers", "0")
    assert only.returncode == 0, only.stderr
    assert not (tmp_path / "only" / "plant_000.ply").exists()
    bad = _cli("synth", tmp_path / "bad", "--photos-only", "--photo-width", "50")
    assert bad.returncode == 1 and "too small" in bad.stderr


def test_cli_markers_sheet_and_detect(tmp_path):
    proc = _cli("markers", "--out", tmp_path / "sheet.png", "--size-mm", "40", "--ids", "2", "4", "6", "--dpi", "100")
    assert proc.returncode == 0, proc.stderr
    sheet = np.asarray(Image.open(tmp_path / "sheet.png").convert("L"))
    assert sheet.shape == (round(297 / 25.4 * 100), round(210 / 25.4 * 100))
    assert sorted(detect_markers(sheet)) == [2, 4, 6]
    found = _cli("markers", "--detect", tmp_path / "sheet.png")
    assert found.returncode == 0, found.stderr
    assert sorted(json.loads(found.stdout)[str(tmp_path / "sheet.png")]) == ["2", "4", "6"]
    bad = _cli("markers", "--out", tmp_path / "x.png", "--ids", "77")
    assert bad.returncode == 1 and "not in DICT_4X4_50" in bad.stderr
    missing = _cli("markers")
    assert missing.returncode == 1 and "--out" in missing.stderr
