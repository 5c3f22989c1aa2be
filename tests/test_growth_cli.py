"""The env, growth and validate commands run as a user runs them: ``.venv/bin/phenomvs``, real files."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phenomvs.cloud import PointCloud
from phenomvs.cloud.io import write_cloud
from phenomvs.growth import load_layout, parse_observations
from phenomvs.growth import synth_climate as sc
from phenomvs.growth.validate import validation_report

PHENOMVS = Path(sys.executable).parent / "phenomvs"


def run(*args, check=True):
    proc = subprocess.run([str(PHENOMVS), *map(str, args)], capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def greenhouse(tmp_path_factory):
    out = tmp_path_factory.mktemp("gh")
    run("env", "synth", out, "--rows", "4", "--columns", "6", "--days", "1")
    return out


def test_env_map_and_select(greenhouse):
    d = greenhouse
    env = json.loads(run("env", "map", d / "readings.csv", "--layout", d / "layout.json", "--variable", "light",
                         "--png", d / "light.png", "--json").stdout)
    layout = load_layout(d / "layout.json")
    assert env["unit"] == "lx" and set(env["plants"]) == set(layout.codes())
    assert (d / "light.png").read_bytes()[:4] == b"\x89PNG"
    truth = sc.true_daily_mean(layout, layout.positions(), "light")
    est = np.array([env["plants"][c] for c in layout.codes()])
    assert np.abs(est - truth).max() < 0.15 * np.ptp(truth)
    chosen = json.loads(run("env", "select", d / "readings.csv", "--layout", d / "layout.json", "-k", "3",
                            "--variables", "light,temperature", "--json").stdout)
    assert [c["rank"] for c in chosen["choices"]] == [1, 2, 3]
    assert all(c["reason"] for c in chosen["choices"])
    text = run("env", "select", d / "readings.csv", "--layout", d / "layout.json", "-k", "2").stdout
    assert "most extreme conditions" in text and "range spanned" in text


def test_growth_fit_compare_and_validate(greenhouse):
    d = greenhouse
    codes = "1-1,1-6,4-1,4-6,2-3,3-4"
    run("growth", "synth", d, "--layout", d / "layout.json", "--plants", codes)
    layout = load_layout(d / "layout.json")
    fits = json.loads(run("growth", "fit", d / "observations.csv", "--json").stdout)["plants"]
    for code in codes.split(","):
        best = fits[code]["fits"][fits[code]["best"]]
        # The parametric plants grow logistically with 1 % noise: K within 5 % of the truth.
        assert best["params"]["K"] == pytest.approx(sc.plant_response(layout, code).K, rel=0.05)
    series = json.loads(run("growth", "series", d / "observations.csv", "--plant", "1-1", "--json").stdout)
    assert list(series["plants"]) == ["1-1"] and len(series["plants"]["1-1"]["rates"]["absolute"]) == 6
    result = json.loads(run("growth", "compare", d / "observations.csv", "--readings", d / "readings.csv",
                            "--layout", d / "layout.json", "--variable", "light", "--yield", d / "yield.csv",
                            "--png", d / "cmp.png", "--json").stdout)
    assert set(result["groups"]["high"]) == {"1-1", "1-6", "2-3"}  # the south rows get more light
    assert result["final"]["difference"] > 0 and result["final"]["p"] < 0.05
    assert "fruit_weight" in result["yield"] and (d / "cmp.png").exists()
    report = json.loads(run("validate", d / "manual.csv", d / "observations.csv", "--png", d / "s.png",
                            "--json").stdout)
    direct = validation_report(parse_observations(d / "manual.csv"), parse_observations(d / "observations.csv"))
    for trait, stats in direct["traits"].items():
        assert report["traits"][trait]["r2"] == pytest.approx(stats["r2"], rel=1e-6)
        assert report["traits"][trait]["mape"] == pytest.approx(stats["mape"], rel=1e-6)
    table = run("validate", d / "manual.csv", d / "observations.csv").stdout
    assert "plant_height" in table and "MAPE" in table


def test_bad_upload_is_refused_whole(greenhouse, tmp_path):
    d = greenhouse
    rows = list(csv.reader(open(d / "readings.csv")))
    rows[2][0] = "2024-02-26 01:00"  # no time zone (line 3)
    rows[4][5] = "hot"  # temperature not a number (line 5)
    bad = tmp_path / "bad.csv"
    with open(bad, "w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    proc = run("env", "map", bad, "--layout", d / "layout.json", "--variable", "light", check=False)
    assert proc.returncode == 1
    err = proc.stderr.strip()
    assert err.startswith("phenomvs: error: ") and "\n" not in err
    assert "2 bad lines, nothing imported" in err and "line 3:" in err and "line 5:" in err
    proc = run("growth", "fit", d / "readings.csv", check=False)  # readings are not observations
    assert proc.returncode == 1 and "bad lines" in proc.stderr


def test_validate_cloud_with_a_transform(tmp_path):
    rng = np.random.default_rng(0)
    reference = rng.uniform(-0.1, 0.1, (3000, 3))
    shift = np.array([0.2, 0.0, 0.0])
    write_cloud(tmp_path / "ref.ply", PointCloud(reference))
    write_cloud(tmp_path / "cap.ply", PointCloud(reference - shift))
    transform = np.eye(4)
    transform[:3, 3] = shift
    (tmp_path / "t.json").write_text(json.dumps(transform.tolist()))
    out = json.loads(run("validate-cloud", tmp_path / "ref.ply", tmp_path / "cap.ply", "--transform",
                         tmp_path / "t.json", "--json").stdout)
    assert out["hausdorff"] < 1e-6 and out["f_score"] == {"5mm": 1.0, "10mm": 1.0}
    (tmp_path / "t.json").write_text("[1, 2, 3]")
    proc = run("validate-cloud", tmp_path / "ref.ply", tmp_path / "cap.ply", "--transform", tmp_path / "t.json",
               check=False)
    assert proc.returncode == 1 and "4 x 4" in proc.stderr


@pytest.mark.slow
def test_twin_cohort_measured_by_the_pipeline(greenhouse, tmp_path):
    d = greenhouse
    run("growth", "synth", tmp_path, "--layout", d / "layout.json", "--plants", "1-1", "--captures", "2",
        "--twins", "--points", "8000")
    computed = parse_observations(tmp_path / "observations.csv")
    manual = parse_observations(tmp_path / "manual.csv")
    assert set(computed.trait.tolist()) >= {"plant_height", "plant_width", "stem_length"}
    report = validation_report(manual, computed)
    # Stage-1 and stage-2 twins (10-30 cm) measured from 8000 points against a 1 cm tape: within a few cm.
    assert report["traits"]["plant_height"]["n"] == 2 and report["traits"]["plant_height"]["mae"] < 0.03
