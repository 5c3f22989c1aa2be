"""Validation against manual measurements (a twin cohort with simulated measuring error) and reference clouds."""

import numpy as np
import pytest

from phenomvs.errors import PhenoMVSError
from phenomvs.growth import parse_observations
from phenomvs.growth.tables import iso_time
from phenomvs.growth.validate import bland_altman, scatter_png, validate_cloud, validation_report
from phenomvs.synth import make_twin

TRAITS = ("plant_height", "plant_width", "stem_length")
DAY = 86400.0
T0 = 1709546400.0  # 2024-03-04T10:00:00Z


@pytest.fixture(scope="module")
def cohort():
    """Three twin plants at two stages a fortnight apart: true traits, computed (1 % pipeline error)
    and manual (1 cm tape error, in cm, dated the day after the capture)."""
    rng = np.random.default_rng(21)
    twins, computed, manual = {}, [], []
    for plant, seed in (("1-1", 101), ("1-2", 102), ("2-1", 103)):
        for week, stage in ((0, 2), (2, 4)):
            twin = make_twin(stage, seed, n_points=500)
            twins[(plant, week)] = twin
            when = T0 + 7 * week * DAY
            for trait in TRAITS:
                true = twin.truth[trait]
                computed.append({"plant": plant, "captured_at": iso_time(when), "trait": trait,
                                 "value": true * (1 + 0.01 * rng.standard_normal()), "unit": "m"})
                manual.append({"plant": plant, "date": iso_time(when + DAY)[:10], "trait": trait,
                               "value": 100 * (true + 0.01 * rng.standard_normal()), "unit": "cm"})
    return twins, computed, manual


def test_report_matches_direct_computation(cohort):
    _, computed, manual = cohort
    report = validation_report(parse_observations(manual), parse_observations(computed))
    assert report["unmatched"] == [] and len(report["pairs"]) == len(manual)
    for trait in TRAITS:
        m = np.array([r["value"] / 100 for r in manual if r["trait"] == trait])
        c = np.array([r["value"] for r in computed if r["trait"] == trait])
        s = report["traits"][trait]
        assert s["n"] == 6 and s["unit"] == "m"
        assert s["r2"] == pytest.approx(1 - np.sum((m - c) ** 2) / np.sum((m - m.mean()) ** 2))
        assert s["mape"] == pytest.approx(100 * np.mean(np.abs(m - c) / m))
        assert s["mae"] == pytest.approx(np.mean(np.abs(c - m)))
        assert s["rmse"] == pytest.approx(np.sqrt(np.mean((c - m) ** 2)))
        d = c - m
        ba = s["bland_altman"]
        assert ba["bias"] == pytest.approx(d.mean())
        assert ba["loa_high"] - ba["loa_low"] == pytest.approx(2 * 1.96 * d.std(ddof=1))
        # A 1 cm tape error against 1 % pipeline error on plants 0.2-0.8 m: the methods agree closely.
        assert s["r2"] > 0.95 and abs(ba["bias"]) < 0.02


def test_pairs_are_the_right_plant_and_capture(cohort):
    _, computed, manual = cohort
    report = validation_report(parse_observations(manual), parse_observations(computed))
    by_key = {(r["plant"], r["trait"], r["captured_at"]): r["value"] for r in computed}
    for pair in report["pairs"]:
        assert pair["computed"] == pytest.approx(by_key[(pair["plant"], pair["trait"], pair["captured_at"])])
        assert pair["measured_at"][:10] > pair["captured_at"][:10]  # the day after


def test_tolerance_and_unmatched(cohort):
    _, computed, manual = cohort
    same_day = validation_report(parse_observations(manual + [{"plant": "9-9", "date": "2024-03-05",
                                                               "trait": "plant_height", "value": 10, "unit": "cm"}]),
                                 parse_observations(computed), tolerance_days=1)
    assert same_day["unmatched"] == [{"plant": "9-9", "trait": "plant_height", "measured_at": "2024-03-05T12:00:00Z",
                                      "reason": "no computed value of this plant and trait"}]
    with pytest.raises(PhenoMVSError, match="no manual measurement matches"):
        validation_report(parse_observations(manual), parse_observations(computed), tolerance_days=0)


def test_bland_altman_by_hand():
    out = bland_altman([1.0, 2.0, 3.0], [1.1, 2.3, 2.9])
    d = np.array([0.1, 0.3, -0.1])
    assert out["bias"] == pytest.approx(0.1) and out["sd"] == pytest.approx(d.std(ddof=1))
    assert out["loa_low"] == pytest.approx(0.1 - 1.96 * d.std(ddof=1))


def test_scatter_png(cohort, tmp_path):
    _, computed, manual = cohort
    report = validation_report(parse_observations(manual), parse_observations(computed))
    data = scatter_png(report, tmp_path / "s.png")
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "s.png").read_bytes() == data


def test_cloud_metrics_with_a_known_transform(cohort):
    twin = cohort[0][("1-1", 2)]
    reference = twin.cloud.points
    angle = np.radians(20.0)
    transform = np.eye(4)
    transform[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    transform[:3, 3] = [0.3, -0.1, 0.05]
    inverse = np.linalg.inv(transform)
    # The capture: the reference seen in another frame, with one stray point 4 cm off the plant's top.
    top = reference[np.argmax(reference[:, 2])]
    stray = top + np.array([0.0, 0.0, 0.04])
    stray_distance = np.min(np.linalg.norm(reference - stray, axis=1))
    capture = np.vstack([reference, stray]) @ inverse[:3, :3].T + inverse[:3, 3]
    out = validate_cloud(reference, capture, transform=transform)
    assert out["hausdorff"] == pytest.approx(stray_distance, abs=1e-9)  # the outlier dominates Hausdorff ...
    assert out["f_score"]["5mm"] == pytest.approx(2 * (len(reference) / (len(reference) + 1)) /
                                                  (len(reference) / (len(reference) + 1) + 1))  # ... not the F-score
    assert out["chamfer"] == pytest.approx(0.5 * stray_distance / (len(reference) + 1), rel=1e-6)
    with pytest.raises(PhenoMVSError, match="4 x 4"):
        validate_cloud(reference, capture, transform=np.eye(3))


def test_cloud_after_automatic_registration(cohort):
    twin = cohort[0][("2-1", 2)]
    rng = np.random.default_rng(2)
    reference = twin.cloud.points
    angle = np.radians(35.0)
    rotation = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    capture = (reference + rng.normal(0, 0.0005, reference.shape)) @ rotation.T + [0.5, 0.2, -0.3]
    out = validate_cloud(reference, capture)
    assert out["registration"]["method"].startswith("fpfh")
    assert out["chamfer"] < 0.002 and out["f_score"]["5mm"] > 0.95 and out["f_score"]["10mm"] >= out["f_score"]["5mm"]
