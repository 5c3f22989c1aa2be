"""Rig model and files: HALCON / COLMAP / PhenoMVS readers, turntables, lens models, validation errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from phenomvs.errors import PhenoMVSError
from phenomvs.rig.io import (
    halcon_pose_matrix,
    read_colmap_text,
    read_halcon_dir,
    read_halcon_param,
    read_halcon_pose,
    read_rig,
    write_rig,
)
from phenomvs.rig.model import Camera, Rig, Turntable, distort, look_at, rotation_x, rotation_y, rotation_z
from phenomvs.rig.undistort import distort_image, undistort_image
from phenomvs.rig.validate import assign_photos, check_rig, up_from_cameras, view_centre
from phenomvs.settings import data_dir

MARVIN = data_dir() / "tomatowur_marvin_views" / "camera_params_marvin"


def _camera(name="c0", centre=(1.0, 0.0, 0.5), target=(0.0, 0.0, 0.5), w=64, h=48, model="pinhole", dist=None):
    R, t = look_at(centre, target)
    return Camera(name=name, width=w, height=h, fx=60.0, fy=61.0, cx=w / 2 + 0.3, cy=h / 2 - 0.2, rotation=R,
                  translation=t, model=model, distortion=dist or {}, photo=f"{name}.png")


# ------------------------------------------------------------------ HALCON


HALCON_PARAM = """ParGroup: Camera: Parameter;
Focus:foc:\t0.012;
\tDOUBLE:0.0:;
Kappa:kappa:\t-300.0;
Sx:sx:\t4e-006;
Sy:sy:\t4.1e-006;
Cx:cx:\t320.0;
Cy:cy:\t240.5;
ImageWidth:imgw:\t640;
ImageHeight:imgh:\t480;
"""


def test_halcon_param_units(tmp_path):
    path = tmp_path / "a_param.dat"
    path.write_text(HALCON_PARAM)
    p = read_halcon_param(path)
    assert p["fx"] == pytest.approx(0.012 / 4e-6) and p["fy"] == pytest.approx(0.012 / 4.1e-6)
    assert (p["cx"], p["cy"]) == (320.5, 241.0)  # HALCON's pixel centre (0, 0) -> (0.5, 0.5)
    # kappa on the sensor (1/m^2) becomes k in normalised coordinates: the same distorted pixel.
    xd = np.array([[200.0 * 4e-6 / 0.012, 0.0]])  # 200 px right of the centre, normalised
    r_sensor = 200.0 * 4e-6
    undist_sensor = r_sensor / (1 - 300.0 * r_sensor ** 2)
    from phenomvs.rig.model import undistort_points

    assert undistort_points(xd, "division", p["distortion"])[0, 0] * 0.012 == pytest.approx(undist_sensor, rel=1e-12)


def test_halcon_pose_codes():
    a, b, c = 10.0, -20.0, 30.0
    t = (0.1, -0.2, 0.3)
    M0 = halcon_pose_matrix(0, (a, b, c), t)  # Rp+T, gba
    R_gba = rotation_x(np.radians(a)) @ rotation_y(np.radians(b)) @ rotation_z(np.radians(c))
    assert np.allclose(M0[:3, :3], R_gba) and np.allclose(M0[:3, 3], t)
    M2 = halcon_pose_matrix(2, (a, b, c), t)  # abg
    assert np.allclose(M2[:3, :3], rotation_z(np.radians(c)) @ rotation_y(np.radians(b)) @ rotation_x(np.radians(a)))
    assert not np.allclose(M0[:3, :3], M2[:3, :3])
    M8 = halcon_pose_matrix(8, (a, b, c), t)  # R(p-T)
    p = np.array([0.5, 0.4, -0.3])
    assert np.allclose(M8[:3, :3] @ p + M8[:3, 3], R_gba @ (p - np.array(t)))
    # Rodrigues: axis z, 90 degrees -> tan(45) = 1.
    M4 = halcon_pose_matrix(4, (0.0, 0.0, 1.0), t)
    assert np.allclose(M4[:3, :3], rotation_z(np.pi / 2))
    with pytest.raises(PhenoMVSError, match="coordinate_system"):
        halcon_pose_matrix(16, (a, b, c), t)


def test_halcon_pose_file(tmp_path):
    path = tmp_path / "a_pose.dat"
    path.write_text("# pose\nf 0\n\nr 90 0 0\n\nt 1 2 3\n")
    M = read_halcon_pose(path)
    assert np.allclose(M[:3, :3], rotation_x(np.pi / 2)) and np.allclose(M[:3, 3], [1, 2, 3])
    (tmp_path / "b_pose.dat").write_text("r 1 2 3\n")
    with pytest.raises(PhenoMVSError, match="not a HALCON pose file"):
        read_halcon_pose(tmp_path / "b_pose.dat")


@pytest.mark.realdata
def test_read_marvin_calibration():
    if not MARVIN.exists():
        pytest.skip(f"MaxiMarvin calibration not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    rig = read_halcon_dir(MARVIN)
    summary = check_rig(rig)
    assert summary["cameras"] == 15 and summary["image_sizes"] == ["1080x1920"]
    # The K matrices written beside the HALCON files (a pinhole approximation of the division-model
    # cameras, with fx close to fy) agree with Focus / Sx and Focus / Sy within 0.5%.
    for cam in rig:
        K = np.loadtxt(MARVIN / f"{cam.name}_param_matrix.txt", skiprows=1, usecols=1).reshape(3, 3)
        assert cam.fx == pytest.approx(K[0, 0], rel=5e-3) and cam.fy == pytest.approx(K[1, 1], rel=5e-3)
        assert cam.cx - 0.5 == pytest.approx(K[0, 2], abs=1.0)
    # camera_to_world poses: three rings of five cameras about 1.05 m around a vertical axis, all
    # looking at one point; world up is -y (the cameras' image-down axis is +y).
    centre = view_centre(rig)
    up = up_from_cameras(rig)
    assert up @ np.array([0.0, -1.0, 0.0]) > 0.99
    rel = rig.centres - centre
    heights = rel @ up
    radial = np.linalg.norm(rel - np.outer(heights, up), axis=1)
    assert np.all(np.abs(radial - 1.04) < 0.08)
    assert len(np.unique(np.round(heights, 1))) == 3
    # Every optical axis passes within 6 cm of the common centre.
    for cam in rig:
        v = centre - cam.centre
        assert np.linalg.norm(v - (v @ cam.axis) * cam.axis) < 0.06
    # The other reading (world_to_camera) puts every camera within 0.1 m of one point: no rig.
    wrong = read_halcon_dir(MARVIN, pose_maps="world_to_camera")
    assert np.ptp(wrong.centres, axis=0).max() < 0.4


# ------------------------------------------------------------------ PhenoMVS files and COLMAP


def test_yaml_json_round_trip(tmp_path):
    rig = Rig((_camera("a", model="division", dist={"k": -0.02}),
               _camera("b", centre=(0, 1, 0.7), model="opencv", dist={"k1": 0.1, "k2": -0.01, "p1": 1e-3, "p2": 0.0})),
              up=np.array([0.0, 0.0, 1.0]))
    for name in ("rig.yaml", "rig.json"):
        back = read_rig(write_rig(tmp_path / name, rig))
        assert back.names == ["a", "b"] and np.allclose(back.up, [0, 0, 1])
        for x, y in zip(rig, back):
            assert np.allclose(x.rotation, y.rotation) and np.allclose(x.translation, y.translation)
            assert (x.model, x.distortion, x.photo, x.fx, x.cy) == (y.model, y.distortion, y.photo, y.fx, y.cy)


def test_colmap_text_reader(tmp_path):
    R, t = look_at((1.0, 0.5, 0.3), (0, 0, 0))
    # Quaternion of R (w, x, y, z).
    w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
    q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    (tmp_path / "cameras.txt").write_text("# c\n1 PINHOLE 640 480 500 510 320 240\n2 SIMPLE_RADIAL 320 240 300 160 120 "
                                          "0.05\n")
    (tmp_path / "images.txt").write_text(
        "# i\n1 " + " ".join(map(str, q)) + " " + " ".join(map(str, t)) + " 1 one.jpg\n10 20 -1 30 40 5\n"
        "2 1 0 0 0 0 0 1 2 two.jpg\n\n")
    rig = read_colmap_text(tmp_path)
    assert rig.names == ["one", "two"]
    assert np.allclose(rig.cameras[0].rotation, R, atol=1e-9) and np.allclose(rig.cameras[0].translation, t)
    assert (rig.cameras[0].fx, rig.cameras[0].fy, rig.cameras[0].model) == (500.0, 510.0, "pinhole")
    assert rig.cameras[1].model == "opencv" and rig.cameras[1].distortion == {"k1": 0.05}
    assert rig.cameras[1].photo == "two.jpg"


# ------------------------------------------------------------------ turntable


def test_turntable_expansion():
    cam = _camera("tt", centre=(0.8, 0.0, 0.4), target=(0.0, 0.0, 0.3))
    table = Turntable(camera=cam, axis=np.array([0, 0, 1.0]), centre=np.zeros(3), angles_deg=(0, 90, 180, 270))
    rig = table.expand()
    assert len(rig) == 4 and np.allclose(rig.up, [0, 0, 1])
    # A point fixed on the table, turned by theta, is seen by the fixed camera where the expanded
    # camera sees the unturned point.
    p = np.array([[0.1, 0.05, 0.2]])
    for angle, view in zip(table.angles_deg, rig):
        Rz = rotation_z(np.radians(angle))
        uv_fixed, _ = cam.project(p @ Rz.T)
        uv_expanded, _ = view.project(p)
        assert np.allclose(uv_fixed, uv_expanded)
    # The expanded camera centres circle the axis at the camera's radius, the opposite way round.
    centres = rig.centres
    assert np.allclose(np.linalg.norm(centres[:, :2], axis=1), 0.8) and np.allclose(centres[:, 2], 0.4)
    assert np.allclose(centres[1], [0.0, -0.8, 0.4], atol=1e-9)


def test_turntable_file(tmp_path):
    cam = _camera("tt")
    path = write_rig(tmp_path / "tt.yaml", Turntable(camera=cam, axis=np.array([0, 0, 2.0]), centre=np.zeros(3),
                                                     angles_deg=(0.0, 45.0), photos=("a.png", "b.png")))
    rig = read_rig(path)
    assert [c.photo for c in rig] == ["a.png", "b.png"] and len(rig) == 2


# ------------------------------------------------------------------ lens models


@pytest.mark.parametrize("model,coeffs", [("division", {"k": -0.3}), ("division", {"k": 0.2}),
                                          ("opencv", {"k1": -0.2, "k2": 0.05, "p1": 1e-3, "p2": -2e-3, "k3": 0.0})])
def test_lens_round_trip(model, coeffs):
    from phenomvs.rig.model import undistort_points

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.5, 0.5, size=(500, 2))
    back = undistort_points(distort(xy, model, coeffs), model, coeffs)
    assert np.abs(back - xy).max() < (1e-12 if model == "division" else 1e-6)


def test_division_undistortion_of_an_image():
    """A pinhole checkerboard, distorted by the division model and undistorted again, comes back."""
    cam = _camera(model="division", dist={"k": -0.25}, w=160, h=120)
    pin = cam.as_pinhole()
    rows, cols = np.mgrid[0:120, 0:160]
    smooth = 128 + 90 * np.sin(cols / 7.0) * np.cos(rows / 9.0)
    board = np.stack([smooth.astype(np.uint8)] * 3, axis=-1)
    distorted = distort_image(board, pin, cam)
    # The lens really moves pixels: the distorted photo differs from the image away from the centre.
    assert np.abs(distorted[5:30, 5:40].astype(int) - board[5:30, 5:40]).mean() > 20
    restored, target = undistort_image(distorted, cam)
    assert target.model == "pinhole"
    inner = (slice(25, 95), slice(30, 130))  # away from the border the lens pushed out of frame
    assert np.abs(restored[inner].astype(int) - board[inner].astype(int)).mean() < 2.0
    # The maps themselves invert each other to a thousandth of a pixel.
    from phenomvs.rig.undistort import undistortion_maps

    map_x, map_y, _ = undistortion_maps(cam)
    uv_d = np.stack([map_x[inner].ravel() + 0.5, map_y[inner].ravel() + 0.5], axis=1)
    xy = np.stack([(uv_d[:, 0] - cam.cx) / cam.fx, (uv_d[:, 1] - cam.cy) / cam.fy], axis=1)
    from phenomvs.rig.model import undistort_points

    und = undistort_points(xy, cam.model, cam.distortion)
    uv_p = np.stack([und[:, 0] * pin.fx + pin.cx, und[:, 1] * pin.fy + pin.cy], axis=1)
    expect = np.stack(np.meshgrid(np.arange(30, 130) + 0.5, np.arange(25, 95) + 0.5), axis=-1).reshape(-1, 2)
    assert np.abs(uv_p - expect).max() < 1e-3
    # And the projection of a 3D point through the lens lands where the undistorted image has it.
    X = np.array([[0.2, 0.1, 0.6]])
    uv_d, _ = cam.project(X)
    uv_p, _ = cam.project(X, distorted=False)
    xy_back = cam.pixel_rays(uv_d)
    assert np.allclose(xy_back, pin.pixel_rays(uv_p), atol=1e-9)


# ------------------------------------------------------------------ validation


def test_validation_errors(tmp_path):
    good = _camera("c0")
    with pytest.raises(PhenoMVSError, match="not a rotation"):
        check_rig(Rig((Camera(**{**good.__dict__, "rotation": np.diag([1.0, 1.0, -1.0])}),)))
    with pytest.raises(PhenoMVSError, match="unknown distortion model 'fisheye'"):
        check_rig(Rig((Camera(**{**good.__dict__, "model": "fisheye"}),)))
    bad = {"format": "phenomvs-rig", "cameras": [{"name": "x", "width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 5,
                                                  "cy": 5, "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]],
                                                  "translation": [0, 0, 0]}]}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(PhenoMVSError, match="not a rotation"):
        read_rig(tmp_path / "bad.json")
    bad["cameras"][0]["rotation"] = np.eye(3).tolist()
    bad["cameras"][0]["model"] = "division"
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(PhenoMVSError, match="needs its coefficient 'k'"):
        read_rig(tmp_path / "bad.json")
    (tmp_path / "x.yaml").write_text("cameras: []\n")
    with pytest.raises(PhenoMVSError, match="not a PhenoMVS rig file"):
        read_rig(tmp_path / "x.yaml")

    # Photos: missing camera for a photo, photo of the wrong size.
    photos = tmp_path / "photos"
    photos.mkdir()
    rig = Rig((_camera("c0"), _camera("c1", centre=(0, 1, 0.5))))
    for name in ("c0", "c1"):
        Image.new("RGB", (64, 48)).save(photos / f"{name}.png")
    assert [c.name for c, _ in assign_photos(rig, photos)] == ["c0", "c1"]
    Image.new("RGB", (64, 48)).save(photos / "stray.png")
    with pytest.raises(PhenoMVSError, match="no camera for photo stray.png"):
        assign_photos(rig, photos)
    assert len(assign_photos(rig, photos, select="c*.png")) == 2
    Image.new("RGB", (48, 64)).save(photos / "c1.png")
    with pytest.raises(PhenoMVSError, match="c1.png: photo is 48x64 but camera c1 is calibrated for 64x48"):
        assign_photos(rig, photos, select="c*.png")


def test_cli_check_and_convert(tmp_path, capsys):
    from phenomvs.cli import main

    folder = tmp_path / "halcon"
    folder.mkdir()
    (folder / "cam003_param.dat").write_text(HALCON_PARAM)
    (folder / "cam003_pose.dat").write_text("f 0\nr 0 0 0\nt 0 0 -1\n")
    out = tmp_path / "rig.yaml"
    assert main(["rig", "convert", str(folder), "--out", str(out)]) == 0
    rig = read_rig(out)
    # camera_to_world: the camera sits at (0, 0, -1) in the world.
    assert np.allclose(rig.cameras[0].centre, [0, 0, -1]) and rig.cameras[0].photo == "*cam_03.*"
    assert main(["rig", "check", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.split("\n", 1)[1])["cameras"] == 1
    assert main(["rig", "check", str(tmp_path / "missing.yaml")]) != 0
