"""The command line, run as a user runs it: a real process, real files."""

import json
import subprocess
import sys

import numpy as np
import pytest

from phenomvs.cloud import PointCloud
from phenomvs.cloud.io import read_cloud, write_cloud
from scenes import apply, potted_plant, random_pose


def run(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "phenomvs", *map(str, args)], capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def scene_ply(tmp_path_factory):
    points, colors, labels = potted_plant(seed=11)
    pose = random_pose(11)
    path = tmp_path_factory.mktemp("cli") / "plant.ply"
    write_cloud(path, PointCloud(apply(pose, points), colors=colors, fields={"organ": labels}))
    return path, pose


def test_traits_json(scene_ply):
    path, _ = scene_ply
    result = json.loads(run("traits", path, "--json").stdout)
    assert result["schema"] == "phenomvs.traits/1"
    assert result["plant_height"] == pytest.approx(0.5, rel=0.02)
    assert result["fruits"] == [] and result["fruit_count"] == 0  # the scene has no fruit
    assert result["leaf_number"] == 4  # the scene's stem carries four leaf plates


def test_traits_table_is_readable(scene_ply):
    out = run("traits", scene_ply[0]).stdout
    assert "plant_height" in out and "0.50" in out
    assert "length cm" in out  # the per-leaf table
    assert "not measured yet" not in out  # every trait of the scene is measured
    assert "{" not in out.splitlines()[0]


def test_traits_out_writes_aligned_plant_and_result(scene_ply, tmp_path):
    path, _ = scene_ply
    run("traits", path, "--labels", "organ", "--up", "auto", "--out", tmp_path / "o")
    plant = read_cloud(tmp_path / "o" / "plant.ply")
    result = json.loads((tmp_path / "o" / "traits.json").read_text())
    assert len(plant) == result["quality"]["points"]
    assert plant.points[:, 2].max() == pytest.approx(result["plant_height"], abs=1e-6)
    assert plant.points[:, 2].min() > -0.01  # stands on z = 0


def test_up_given_as_vector(scene_ply):
    path, pose = scene_ply
    up = ",".join(f"{v:.6f}" for v in pose[:3, :3] @ [0, 0, 1])
    result = json.loads(run("traits", path, "--json", f"--up={up}").stdout)  # = form: up may start with "-"
    assert result["plant_height"] == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "empty"),
        (b"\xff\xd8\xff\xe0 not a ply", "looks like a JPEG"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n" + b"\0" * 120, "truncated: expected 1000 vertices"),
    ],
    ids=["empty", "jpeg-as-ply", "truncated"],
)
def test_bad_files_give_one_line_error(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    proc = run("traits", path, check=False)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phenomvs: error:") and message in lines[0]
    assert "Traceback" not in proc.stderr


def test_missing_file_and_bad_up(tmp_path):
    proc = run("traits", tmp_path / "none.ply", check=False)
    assert proc.returncode == 1 and "no such file" in proc.stderr
    proc = run("traits", tmp_path / "none.ply", "--up", "0,0", check=False)
    assert proc.returncode == 1 and "--up" in proc.stderr


def test_all_nan_cloud_is_a_clear_error(tmp_path):
    path = tmp_path / "nan.ply"
    write_cloud(path, PointCloud(np.full((50, 3), np.nan)))
    proc = run("traits", path, check=False)
    assert proc.returncode == 1 and "finite points" in proc.stderr


def test_usage_errors_exit_2():
    assert run("synth", "/tmp/x", "--stage", "9", check=False).returncode == 2
    assert run("bogus", check=False).returncode == 2


def test_synth_then_traits_round_trip(tmp_path):
    out = tmp_path / "twins"
    listed = run("synth", out, "--plants", "2", "--stage", "3", "--seed", "5", "--points", "60000").stdout.split()
    assert sorted(p.split("/")[-1] for p in listed) == sorted(
        f"plant_{i:03d}{suffix}" for i in range(2) for suffix in (".ply", "_mesh.ply", "_truth.json"))
    truth = json.loads((out / "plant_001_truth.json").read_text())
    result = json.loads(run("traits", out / "plant_001.ply", "--json").stdout)
    assert result["plant_height"] == pytest.approx(truth["plant_height"], rel=0.02)
    assert result["plant_width"] == pytest.approx(truth["plant_width"], rel=0.05)
    # manual mode: the twin's own labels say which points are plant
    labelled = json.loads(run("traits", out / "plant_001.ply", "--json", "--labels", "label").stdout)
    assert labelled["plant_height"] == pytest.approx(truth["plant_height"], rel=0.02)


@pytest.mark.slow
def test_demo_prints_true_against_measured():
    out = run("demo", "--stages", "3", "--points", "80000").stdout
    assert out.startswith("stage 3:")
    for key in ("plant_height", "plant_width", "plant_depth", "plant_volume"):
        line = next(line for line in out.splitlines() if line.startswith(key))
        error = float(line.split()[3].rstrip("%"))
        assert abs(error) < 10, line


def test_out_onto_a_file_is_a_one_line_error(scene_ply, tmp_path):
    # Refused before the cloud is measured: nothing is printed or written, the file is left as it was.
    blocker = tmp_path / "taken"
    blocker.write_text("mine")
    proc = run("traits", scene_ply[0], "--out", blocker, check=False)
    assert proc.returncode == 1 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr == f"phenomvs: error: --out {blocker} is a file, not a folder\n"
    assert [p.name for p in tmp_path.iterdir()] == ["taken"] and blocker.read_text() == "mine"


def test_out_that_cannot_be_a_folder_is_checked_before_the_cloud_is_read(tmp_path):
    # With a cloud that does not exist, the error is still --out's: the path is checked first, the cloud is never
    # read. A path under a file cannot be a folder either.
    blocker = tmp_path / "taken"
    blocker.write_text("mine")
    for out, why in ((blocker, "is a file"), (blocker / "o", f"is under {blocker}, a file")):
        proc = run("traits", tmp_path / "missing.ply", "--out", out, check=False)
        assert proc.returncode == 1 and proc.stdout == ""
        assert proc.stderr == f"phenomvs: error: --out {out} {why}, not a folder\n"
    assert [p.name for p in tmp_path.iterdir()] == ["taken"] and blocker.read_text() == "mine"
