"""Time and accuracy of the skeleton methods on twins' stems, at 10k points.

    .venv/bin/python bench/bench_skeleton.py [--seeds 0 1] [--points 10000]

Two inputs per twin (stage 5): the stem points alone, and stem + leaf
points, each subsampled to ``--points``. Accuracy against the true stem
axis (tw.model.stem.axis): for the stem, the error of the longest path from
the base against the axis' length and the mean distance from the
skeleton's nodes to the axis; for stem + leaves, the mean distance from the
true axis to the skeleton (how well the stem is recovered inside the plant).
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.labels import Organ
from phenomvs.skeleton import available_methods, skeletonize
from phenomvs.synth import make_twin


def _subsample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return points if len(points) <= n else points[np.sort(rng.choice(len(points), n, replace=False))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--points", type=int, default=10_000)
    args = parser.parse_args()
    print("| method | input | twin | points | seconds | speed-up vs L1-medial | stem length error "
          "| node-axis mean (mm) | axis-skeleton mean (mm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    # L1-medial (the paper's method) first: every other method is timed against it on the same points.
    methods = ["l1medial"] + [m for m in available_methods() if m != "l1medial"]
    for seed in args.seeds:
        tw = make_twin(5, seed, 400_000)
        cloud = tw.cloud_in_model_frame()
        label = cloud.fields["label"]
        axis = tw.model.stem.axis
        inputs = {
            "stem": _subsample(cloud.points[label == Organ.STEM], args.points, seed),
            "stem+leaf": _subsample(cloud.points[(label == Organ.STEM) | (label == Organ.LEAF)], args.points, seed),
        }
        reference: dict[str, float] = {}
        for method in methods:
            for name, pts in inputs.items():
                start = time.perf_counter()
                sk = skeletonize(pts, method)
                seconds = time.perf_counter() - start
                reference.setdefault(name, seconds)
                axis_to_skeleton = cKDTree(sk.nodes).query(axis.points)[0].mean() * 1e3
                if name == "stem":
                    length = sk.path_length(sk.longest_path(sk.root))
                    error = f"{100.0 * (length / axis.length - 1.0):+.1f} %"
                    node_axis = f"{cKDTree(axis.points).query(sk.nodes)[0].mean() * 1e3:.2f}"
                else:
                    error, node_axis = "-", "-"
                print(f"| {method} | {name} | 5/{seed} | {len(pts)} | {seconds:.2f} | {reference[name] / seconds:.1f}x "
                      f"| {error} | {node_axis} | {axis_to_skeleton:.2f} |")


if __name__ == "__main__":
    main()
