"""Accuracy of the plant traits against digital twins' exact truth.

Twins of every growth stage, with the defects of multi-view stereo (noise,
uneven density, occlusion holes, outliers, colour variation), in random
poses, measured without hints. The bars are the issue's: plant height MAPE
<= 2 %, width and depth <= 5 %, convex-hull volume <= 10 %. Truth comes from
the plant model (its mesh and curves), never from the sampled points.
"""

import numpy as np
import pytest

from phenomvs.evaluate import mape, r2
from phenomvs.pipeline import measure_plant
from phenomvs.pipeline.plant import MeasureOptions
from phenomvs.synth import make_twin

BARS = {"plant_height": 2.0, "plant_width": 5.0, "plant_depth": 5.0, "plant_volume": 10.0}
COHORT = [(stage, seed) for stage in range(1, 8) for seed in (11, 12)]


@pytest.fixture(scope="module")
def cohort():
    # Plant-level traits only: they do not depend on the organ stages (the same values with them, measured
    # on stages 2, 5 and 7), which take 85 % of the time; tests/test_organs.py measures the organs.
    pairs = []
    for stage, seed in COHORT:
        twin = make_twin(stage, seed=seed, n_points=120_000)
        pairs.append((twin.truth, measure_plant(twin.cloud, MeasureOptions(organs=False)).result))
    return pairs


@pytest.mark.parametrize("trait", list(BARS))
def test_mape_within_bar(cohort, trait):
    true = np.array([t[trait] for t, _ in cohort])
    measured = np.array([m[trait] for _, m in cohort])
    assert mape(true, measured) <= BARS[trait], dict(zip(COHORT, np.round(100 * (measured - true) / true, 2)))


def test_r2_of_height_width_depth(cohort):
    for trait in ("plant_height", "plant_width", "plant_depth"):
        true = np.array([t[trait] for t, _ in cohort])
        measured = np.array([m[trait] for _, m in cohort])
        assert r2(true, measured) >= 0.98, trait


def test_ground_found_for_every_twin(cohort):
    for (stage, seed), (_, result) in zip(COHORT, cohort):
        assert result["ground"] is not None, (stage, seed)
        assert not any("no ground" in w for w in result["quality"]["warnings"])
