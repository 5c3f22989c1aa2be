"""Leaf length along the leaf's skeleton against the twin's truth, with the true organ labels.

With the segmentation taken from the twin's labels, what is left is the
length method itself: from the petiole's exit on the stem surface to the
terminal leaflet's tip. The level-set skeleton's last node is the centroid
of the last band, centimetres short of the tip on large leaves; the curve
must end at the tip.
"""

import numpy as np
import pytest

from phenomvs.pipeline import MeasureOptions, measure_plant
from phenomvs.synth import make_twin


@pytest.mark.parametrize("stage,seed", [(5, 7)])
def test_leaf_length_reaches_the_tip(stage, seed):
    twin = make_twin(stage, seed=seed, n_points=150_000)
    m = measure_plant(twin.cloud, MeasureOptions(labels_field="label"))
    pred = {leaf["id"]: leaf["length"] for leaf in m.result["leaves"]}
    pairs = np.array([(t["length"], pred[t["id"]]) for t in twin.truth["leaves"]
                      if pred.get(t["id"]) is not None], dtype=float)
    assert len(pairs) >= 0.8 * len(twin.truth["leaves"])
    error = (pairs[:, 1] - pairs[:, 0]) / pairs[:, 0]
    assert 100 * np.mean(np.abs(error)) <= 10.0  # the leaf length bar
    assert abs(np.mean(error)) <= 0.05  # and no systematic shortfall (it was about -10 %)
