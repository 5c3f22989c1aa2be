"""The pipeline on real clouds of ../shared/data (skipped where the data is absent).

Neither set has manual trait measurements (see each SOURCE.md), so these
tests check that the clouds load, that the ground is found or rightly not
found, and that the traits are plausible against what SOURCE.md says.
"""

from pathlib import Path

import numpy as np
import pytest

from phenomvs.cloud.io import read_cloud
from phenomvs.pipeline import MeasureOptions, measure_plant
from phenomvs.settings import data_dir

pytestmark = pytest.mark.realdata


def _dataset(name: str) -> Path:
    path = data_dir() / name
    if not path.is_dir():
        pytest.skip(f"data set {name!r} not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    return path


@pytest.fixture(scope="module")
def tomatopgt():
    root = _dataset("tomatopgt") / "Data_cSeg_Raw"
    return {date: measure_plant(read_cloud(root / f"BFS_R_{date}.ply")) for date in ("05082025", "05152025")}


def test_tomatopgt_seedling_has_no_ground_and_is_25mm_tall(tomatopgt):
    # SOURCE.md: a ~2.5 cm tall seedling, z up, no soil in the scan (its lowest class is the root collar).
    for measurement in tomatopgt.values():
        result = measurement.result
        assert result["ground"] is None
        assert 0.020 < result["plant_height"] < 0.030
        assert 0.005 < result["plant_width"] < 0.04
        assert result["plant_depth"] <= result["plant_width"]
        assert result["quality"]["points"] > 0.95 * result["quality"]["input_points"]


def test_tomatopgt_seedling_grew_between_dates(tomatopgt):
    early, late = tomatopgt["05082025"].result, tomatopgt["05152025"].result
    assert late["plant_volume"] > early["plant_volume"]
    assert late["canopy_area"] > early["canopy_area"]


def _organ_plant_clouds():
    root = data_dir() / "tomato_organ_clouds"
    return sorted(root.glob("instances_and_traits_*/*_plant_[0-9]_pc.pcd")) if root.is_dir() else []


@pytest.fixture(scope="module")
def organ_plants():
    paths = _organ_plant_clouds()
    if not paths:
        _dataset("tomato_organ_clouds")
    # SOURCE.md: one plant each, cut out by the authors' pipeline from single-view RGB-D frames
    # (sparse, in fragments), metres, greenhouse map frame with z up, up to ~1.35 m tall.
    return {path.name: (read_cloud(path), measure_plant(read_cloud(path), MeasureOptions(up=(0.0, 0.0, 1.0))))
            for path in paths}


def test_greenhouse_plant_clouds_give_plausible_traits(organ_plants):
    assert len(organ_plants) == 16
    for name, (cloud, measurement) in organ_plants.items():
        result = measurement.result
        extent = np.ptp(cloud.points, axis=0)
        assert result["ground"] is None, name
        assert 0.3 < result["plant_height"] <= extent[2] + 1e-9, name
        assert result["plant_width"] <= np.hypot(extent[0], extent[1]) + 1e-9, name
        assert result["quality"]["points"] >= 0.7 * len(cloud), name


def test_greenhouse_plant_clouds_are_kept_whole(organ_plants):
    # Without a ground the cloud is taken as the plant; only pieces floating over 20 cm from the
    # rest go. Two of the 16 hold such pieces (33_plant_2: 6 points far below; 33_plant_9: a lobe
    # 0.4 m aside, likely a neighbour's leaves), so the other 14 must come through whole.
    whole = [name for name, (cloud, m) in organ_plants.items()
             if m.result["quality"]["points"] >= 0.99 * len(cloud)
             and m.result["plant_height"] == pytest.approx(np.ptp(cloud.points[:, 2]), rel=1e-6)]
    assert len(whole) >= 14, sorted(set(organ_plants) - set(whole))


def test_greenhouse_stem_overlaps_the_authors_stem_clouds(organ_plants):
    """Our STEM points against the authors' ``*_stem_<k>_pc.pcd`` of the same plant: the share of
    their stem points within 2 cm of one of ours (overlap), and of ours within 2 cm of theirs.

    The bar is what these clouds allow, not the twins' 0.85 IoU: SOURCE.md says the clouds are
    the authors' single-view RGB-D fusions, 400-11 000 points for a 1-1.35 m plant, and most are
    scattered fragments (e.g. 31_plant_1: the authors' stem is one 20 cm stretch above a sparse
    cloud that nowhere joins base to apex), so a base-to-apex stem path exists only in the few
    that hang together. Measured: 4 of 16 overlap >= 80 % (33_plant_1, _2, _3, _5; 3 before
    this work), and on the two sparsest of those (33_plant_2, _5) over 90 % of our stem points
    are theirs too; in the denser 33_plant_1 and _3 we also call stem what they left unlabelled.
    """
    from scipy.spatial import cKDTree

    from phenomvs.labels import Organ

    overlaps = {}
    for name, (cloud, measurement) in organ_plants.items():
        plant_no = name.split("_plant_")[1].split("_")[0]
        path = next(p for p in _organ_plant_clouds() if p.name == name)
        theirs = read_cloud(path.with_name(f"{name.split('_plant_')[0]}_stem_{plant_no}_pc.pcd")).points
        back = np.linalg.inv(measurement.transform)
        plant = measurement.plant
        ours = plant.points[plant.fields["label"] == Organ.STEM] @ back[:3, :3].T + back[:3, 3]
        if len(ours) == 0:
            overlaps[name] = (0.0, 0.0)
            continue
        overlaps[name] = (float(np.mean(cKDTree(ours).query(theirs)[0] < 0.02)),
                          float(np.mean(cKDTree(theirs).query(ours)[0] < 0.02)))
    good = sorted(name for name, (recall, _) in overlaps.items() if recall >= 0.8)
    assert len(good) >= 4, overlaps
    assert sum(overlaps[name][1] >= 0.9 for name in good) >= 2, overlaps


@pytest.mark.parametrize("date", ["05082025", "05152025"])
def test_tomatopgt_junction_found_and_segmentation_scored(date):
    """The seedling's manual labels: a node within 1 cm of the annotated junction (where the
    cotyledons' stalks leave the stem), and the automatic labels scored against them."""
    from scipy.spatial import cKDTree

    from phenomvs.cloud.io import TOMATOPGT_TXT_FIELDS
    from phenomvs.evaluate import segmentation_scores

    path = _dataset("tomatopgt") / "Data_cGraph_Annotated" / f"BFS_{date}_annotated_ext.txt"
    cloud = read_cloud(path, fields=TOMATOPGT_TXT_FIELDS)
    measurement = measure_plant(cloud)
    aligned = cloud.points @ measurement.transform[:3, :3].T + measurement.transform[:3, 3]
    classes = cloud.fields["class"]
    junction = aligned[classes == 2].mean(axis=0)  # SOURCE.md: 2 = JUNC
    assert np.linalg.norm(measurement.stem.nodes - junction, axis=1).min() < 0.01

    # SOURCE.md's classes to ours: root, junction, stem, sucker -> stem; cotyledon, stalk,
    # primordium, compound leaf -> leaf; -1 unlabelled.
    ours = {0: 1, 2: 1, 7: 1, 8: 1, 1: 2, 3: 2, 6: 2, 9: 2}
    truth = np.array([ours.get(int(c), -1) for c in classes])
    _, nearest = cKDTree(measurement.plant.points).query(aligned)
    scores = segmentation_scores(truth, measurement.plant.fields["label"][nearest], classes=[1, 2])
    # Measured when written: stem IoU 0.31-0.36, leaf IoU 0.52 (a 2.5 cm seedling is below what the
    # segmentation is tuned for), asserted at that level so a regression shows; at 2211aeb .942 / .460 stem
    # and .984 / .748 leaf (bench/bench_tomatopgt.py).
    assert scores.per_class[1].iou > 0.25 and scores.per_class[2].iou > 0.45
