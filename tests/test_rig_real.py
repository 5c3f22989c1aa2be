"""The rig path on the real TomatoWUR cabinet views (11 photos, HALCON calibration, human 2D masks)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from phenomvs.rig.carve import CarveView, carve
from phenomvs.rig.evaluate import view_scores
from phenomvs.rig.io import read_halcon_dir
from phenomvs.rig.pipeline import RigOptions, reconstruct_rig
from phenomvs.rig.silhouette import iou, plant_silhouette
from phenomvs.rig.validate import assign_photos
from phenomvs.settings import data_dir

pytestmark = pytest.mark.realdata

ROOT = data_dir() / "tomatowur_marvin_views"
PHOTOS = ROOT / "example_data" / "images" / "Harvest_02_PotNr_27"
LABELS = ROOT / "example_data" / "annotations" / "Harvest_02_PotNr_27"


@pytest.fixture(scope="module")
def marvin():
    if not PHOTOS.exists():
        pytest.skip(f"data set 'tomatowur_marvin_views' not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    rig = read_halcon_dir(ROOT / "camera_params_marvin")
    pairs = assign_photos(rig, PHOTOS, "*cam_??.png")
    images = [np.asarray(Image.open(p).convert("RGB")) for _, p in pairs]
    labels = [np.asarray(Image.open(LABELS / p.name)) for _, p in pairs]
    return rig, pairs, images, labels


def test_silhouettes_match_human_masks(marvin):
    _, pairs, images, labels = marvin
    scores = [iou(plant_silhouette(im), np.isin(lab, (1, 2, 3, 4)), lab != 255) for im, lab in zip(images, labels)]
    # Measured 0.947 to 0.988 (cam014, with the cabinet's corner in view, is the lowest).
    assert min(scores) > 0.92 and np.mean(scores) > 0.96


@pytest.fixture(scope="module")
def reconstruction(marvin, tmp_path_factory):
    rig, *_ = marvin
    return reconstruct_rig(PHOTOS, rig, tmp_path_factory.mktemp("marvin"),
                           RigOptions(photos="*cam_??.png", voxel=0.006, labels_dir=str(LABELS), traits=False))


def test_projection_matches_masks(reconstruction):
    rep = reconstruction.report
    assert len(rep["photos"]["used"]) == 11
    ev = rep["evaluate"]["plant_without_pole"]
    # Bars from the values measured at 6 mm voxels (4 mm in docs/benchmarks.md: IoU 0.76): the
    # hull's projection covers the annotated plant (recall 0.995, stems 0.986) and meets it with
    # IoU 0.69 on average, 0.62 in the worst view; the rest is the hull's phantom volume between
    # leaves and its half-voxel rim. Far below these, the poses or the lens model would be wrong.
    assert ev["min"]["iou"] > 0.57 and ev["mean"]["iou"] > 0.64
    assert ev["mean"]["recall"] > 0.97
    assert ev["min"]["stem_coverage"] > 0.9
    # A metric, gravity-aligned cloud: about 1 m of plant, pot and pole; up is the world's -y.
    up = np.array(rep["frame"]["up_world"])
    assert up @ np.array([0.0, -1.0, 0.0]) > 0.99
    height = rep["frame"]["extent_m"][2]
    assert 0.75 < height < 1.1


def test_pole_found_where_the_masks_say(reconstruction):
    rep = reconstruction.report
    assert rep["pole"]["found"]
    check = rep["evaluate"]["pole"]["axis_vs_pole_pixels"]
    # The annotated pole pixels lie along the projected 3D pole axis (median 6-8 px from it in
    # 1080x1920 photos, a pole about 20 px wide; 88% within its radius + 3 px) and the removed
    # points cover 90% of them.
    assert check["mean_within_radius"] > 0.8
    assert max(v["median_px"] for k, v in check.items() if k.startswith("cam")) < 12
    assert rep["evaluate"]["pole"]["removed_points_vs_pole_pixels"]["mean"]["recall"] > 0.8
    assert 0.002 < rep["pole"]["radius_m"] < 0.008


def test_leave_one_view_out(marvin, reconstruction):
    """Carve without one photo, project into that photo: the geometry, not the silhouette, is tested."""
    _, pairs, images, labels = marvin
    bounds = np.asarray(reconstruction.report["carve"]["bounds_m"])
    sils = [plant_silhouette(im) for im in images]
    for k in (1, 6):  # a top-ring and a bottom-ring view
        views = [CarveView(c, s) for i, ((c, _), s) in enumerate(zip(pairs, sils)) if i != k]
        hull = carve(views, bounds, voxel=0.006, min_views=4, final_reach=0.5)
        score = view_scores(hull.centres[hull.surface], pairs[k][0], labels[k], hull.voxel, plant_classes=(1, 2, 3, 4))
        # Measured for the held-out views: recall 0.997 / 0.993, IoU 0.61 / 0.58 (with the pole, the
        # held-out photo's phantom volume is not carved away by that photo).
        assert score["recall"] > 0.95 and score["iou"] > 0.5
