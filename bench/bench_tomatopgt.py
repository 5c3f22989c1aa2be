"""The real seedling of ``tomatopgt`` against its manual labels: the nearest node to the annotated junction, and
the point-level stem and leaf IoU (the figures that ``tests/test_realdata.py`` asserts).

    .venv/bin/python bench/bench_tomatopgt.py

Reads ``$PHENOMVS_DATA_DIR/tomatopgt`` (default ``../shared/data``); class mapping as in the test.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.cloud.io import TOMATOPGT_TXT_FIELDS, read_cloud
from phenomvs.evaluate import segmentation_scores
from phenomvs.pipeline import measure_plant
from phenomvs.settings import data_dir

#: SOURCE.md's classes to ours: root, junction, stem, sucker -> stem; cotyledon, stalk, primordium, compound leaf -> leaf.
OURS = {0: 1, 2: 1, 7: 1, 8: 1, 1: 2, 3: 2, 6: 2, 9: 2}
JUNCTION = 2


def main() -> int:
    root = data_dir() / "tomatopgt" / "Data_cGraph_Annotated"
    if not root.exists():
        print(f"skipped: no tomatopgt data at {root} (set PHENOMVS_DATA_DIR)")
        return 0  # a clone without ../shared still runs the rest of make bench
    for date in ("05082025", "05152025"):
        cloud = read_cloud(root / f"BFS_{date}_annotated_ext.txt", fields=TOMATOPGT_TXT_FIELDS)
        m = measure_plant(cloud)
        aligned = cloud.points @ m.transform[:3, :3].T + m.transform[:3, 3]
        classes = cloud.fields["class"]
        junction = aligned[classes == JUNCTION].mean(axis=0)
        gap = np.linalg.norm(m.stem.nodes - junction, axis=1).min()
        truth = np.array([OURS.get(int(c), -1) for c in classes])
        _, nearest = cKDTree(m.plant.points).query(aligned)
        s = segmentation_scores(truth, m.plant.fields["label"][nearest], classes=[1, 2])
        print(f"{date}: nearest node {100 * gap:.2f} cm from the junction; stem IoU {s.per_class[1].iou:.3f}, "
              f"leaf IoU {s.per_class[2].iou:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
