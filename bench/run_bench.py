"""PhenoMVS benchmarks: time and peak memory per stage, trait accuracy on twins (beside the
3DPhenoMVS paper's numbers), and the organ scores on the same twins: node and edge P/R/F1,
internode errors with N matched / unmatched, leaf counts, per-leaf length and area, IoU per class
(bench/organ_sweep.py; it also runs alone on other seeds).

    .venv/bin/python bench/run_bench.py            # everything (about 15 minutes on 2 cores)
    .venv/bin/python bench/run_bench.py --quick    # smaller sizes and cohort, for a smoke run

Writes bench/results/<section>.json and prints Markdown tables for
docs/benchmarks.md. Each cloud size runs in its own process so that its
peak RSS is that size's alone (it includes making the twin). Stage times come
from a plain run; each stage's peak of numpy memory from a second run under
tracemalloc (which slows Python code, so it is not timed). The baseline, run on the same clouds in the same run,
is what a plain Open3D script does: the largest RANSAC plane is the ground,
oriented toward the majority of points, and the largest DBSCAN cluster
above it is the plant.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
ACCURACY_TRAITS = ("plant_height", "plant_width", "plant_depth", "canopy_area", "primary_ratio",
                   "secondary_ratio", "plant_volume", "bbox_volume", "stem_length", "node_number",
                   "internode_length_mean", "leaf_number", "total_leaf_area", "fruit_count")


# ------------------------------------------------------------------ clouds


def bench_cloud(n_points: int, seed: int = 7):
    """A stage-7 twin (a fruiting plant, ~1.5 m) sampled into ``n_points`` points, and its truth."""
    from phenomvs.synth import make_twin

    twin = make_twin(7, seed=seed, n_points=n_points)
    return twin.cloud, twin.truth


# ----------------------------------------------------------- one size, timed


def _time_one_size(n_points: int, with_baseline: bool) -> dict:
    """Run in a child process: read, every pipeline stage, write; and the baseline."""
    from phenomvs.cloud.io import read_cloud, write_cloud
    from phenomvs.pipeline import STAGES, measure_plant

    cloud, truth = bench_cloud(n_points)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cloud.ply"
        write_cloud(path, cloud)
        row = {"points": n_points, "stages": {}}

        # Two passes: times without tracemalloc (it slows Python code), then memory with it.
        start = time.perf_counter()
        loaded = read_cloud(path)
        row["stages"]["read"] = {"seconds": time.perf_counter() - start}
        measurement = measure_plant(loaded)
        for stage in STAGES:
            row["stages"][stage] = {"seconds": measurement.timings[stage]}
        start = time.perf_counter()
        write_cloud(Path(tmp) / "plant.ply", measurement.plant)
        row["stages"]["write"] = {"seconds": time.perf_counter() - start}

        tracemalloc.start()
        read_cloud(path)
        row["stages"]["read"]["peak_mib"] = _traced_peak()
        traced = measure_plant(loaded, progress=lambda stage, done: row["stages"][stage].__setitem__("peak_mib", _traced_peak()))
        write_cloud(Path(tmp) / "plant.ply", traced.plant)
        row["stages"]["write"]["peak_mib"] = _traced_peak()
        tracemalloc.stop()
        row["total_seconds"] = sum(s["seconds"] for s in row["stages"].values())
        row["rss_peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        row["errors_percent"] = _errors(measurement.result, truth)

        if with_baseline:
            start = time.perf_counter()
            baseline = baseline_traits(loaded)
            row["baseline"] = {"seconds": time.perf_counter() - start, "errors_percent": _errors(baseline, truth)}
    return row


def _traced_peak() -> float:
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.reset_peak()
    return peak


def _errors(result: dict, truth: dict) -> dict:
    return {k: None if result.get(k) is None else 100.0 * (result[k] - truth[k]) / truth[k]
            for k in ("plant_height", "plant_width", "plant_depth", "plant_volume")}


# ---------------------------------------------------------------- baseline


def baseline_traits(cloud) -> dict:
    """What a plain Open3D script does: largest plane = ground, largest DBSCAN cluster = plant."""
    import open3d as o3d

    from phenomvs.cloud.ground import rotation_between
    from phenomvs.traits.plant import plant_traits

    o3d.utility.random.seed(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    plane, inliers = pcd.segment_plane(distance_threshold=0.005, ransac_n=3, num_iterations=1000)
    normal, offset = np.asarray(plane[:3]), float(plane[3])
    norm = np.linalg.norm(normal)
    normal, offset = normal / norm, offset / norm
    height = cloud.points @ normal + offset
    if (height > 0.005).sum() < (height < -0.005).sum():  # the plant is where most points are
        normal, offset, height = -normal, -offset, -height
    above = np.flatnonzero(height > 0.01)
    labels = np.asarray(pcd.select_by_index(above.tolist()).cluster_dbscan(eps=0.01, min_points=10))
    if labels.max(initial=-1) < 0:
        return {}
    plant = above[labels == np.bincount(labels[labels >= 0]).argmax()]
    rotation = rotation_between(normal, [0, 0, 1])
    aligned = cloud.points[plant] @ rotation.T
    aligned[:, 2] += offset
    return plant_traits(aligned, ground_found=True)


# ---------------------------------------------------------------- accuracy


#: The 3DPhenoMVS paper's accuracy (Agronomy 2022, 12, 1865), against manual measurements of real plants.
PAPER = {"plant_height": {"r2": 0.97, "mape": 17.23}, "stem_length": {"r2": 0.86, "mape": 13.89},
         "internode_length_mean": {"r2": 0.95, "mape": 20.62}, "leaf_number": {"r2": 0.76, "mape": 8.20}}


def accuracy(plants: int, stages: list[int], n_points: int, with_baseline: bool) -> dict:
    """R² and MAPE per trait over a cohort of twins: ``plants`` plants followed over ``stages``.

    Also the organ scores of :mod:`organ_sweep` (nodes, edges, internodes,
    leaf counts, per-leaf length and area, segmentation IoU) on the same runs:
    the twins' true labels ride through the pipeline as extra point fields.
    """
    from organ_sweep import TRUE_INSTANCE, TRUE_LABEL, score_twin, summary
    from phenomvs.cloud.pointcloud import PointCloud
    from phenomvs.pipeline import measure_plant
    from phenomvs.synth import make_twin

    true: dict[str, list] = {k: [] for k in ACCURACY_TRAITS}
    ours: dict[str, list] = {k: [] for k in ACCURACY_TRAITS}
    base: dict[str, list] = {k: [] for k in ACCURACY_TRAITS}
    failures = {"ours": 0, "baseline": 0}
    seconds = []
    organ_rows: list[dict] = []
    for plant in range(plants):
        for stage in stages:
            twin = make_twin(stage, seed=1000 + plant, n_points=n_points)
            cloud = PointCloud(twin.cloud.points, colors=twin.cloud.colors,
                               fields={TRUE_LABEL: twin.cloud.fields["label"],
                                       TRUE_INSTANCE: twin.cloud.fields["instance"]})
            start = time.perf_counter()
            measurement = measure_plant(cloud)
            seconds.append(time.perf_counter() - start)
            result = measurement.result
            organ_rows.append(score_twin(twin, measurement, seconds[-1]))
            baseline = baseline_traits(twin.cloud) if with_baseline else {}
            failures["ours"] += result["ground"] is None
            failures["baseline"] += with_baseline and not baseline
            for key in ACCURACY_TRAITS:
                true[key].append(twin.truth[key])
                ours[key].append(np.nan if result[key] is None else result[key])
                base[key].append(np.nan if baseline.get(key) is None else baseline[key])
    table = {}
    for key in ACCURACY_TRAITS:
        t = np.array(true[key], float)
        row = {"ours": _stats(t, np.array(ours[key], float))}
        if with_baseline:
            row["baseline"] = _stats(t, np.array(base[key], float))
        table[key] = row
    return {"plants": plants, "stages": stages, "points": n_points, "twins": plants * len(stages),
            "no_ground": failures["ours"], "baseline_failed": failures["baseline"],
            "seconds_per_twin": float(np.mean(seconds)), "traits": table, "organs": summary(organ_rows),
            "organ_rows": organ_rows}


def _stats(true: np.ndarray, computed: np.ndarray) -> dict:
    """R², MAPE (over the non-zero truths) and N of the pairs the method gave a value for."""
    from phenomvs.evaluate import trait_stats

    stats = trait_stats(true, computed)
    none = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
    nonzero = true != 0
    mape = trait_stats(true[nonzero], computed[nonzero]).mape if nonzero.any() else None
    return {"r2": none(stats.r2), "mape": none(mape), "n": int(stats.n)}


# ------------------------------------------------------------------ report


def markdown(timing_rows: list[dict], acc: dict | None) -> str:
    lines = [f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}", ""]
    if timing_rows:
        stages = list(timing_rows[0]["stages"])
        lines += ["| points | " + " | ".join(stages) + " | total | RSS peak | baseline (Open3D plane + DBSCAN) |",
                  "|---:|" + "---:|" * (len(stages) + 3)]
        for row in timing_rows:
            cells = [f"{row['stages'][s]['seconds']:.2f} s / {row['stages'][s]['peak_mib']:.0f} MiB" for s in stages]
            base = row.get("baseline")
            base_text = "—" if base is None else f"{base['seconds']:.2f} s"
            lines.append(f"| {row['points']:,} | " + " | ".join(cells) + f" | **{row['total_seconds']:.2f} s** | "
                         f"{row['rss_peak_mib']:.0f} MiB | {base_text} |")
        lines += ["", "Per stage: seconds / peak of numpy-traced memory. Errors on the benchmark twin (per cent):", "",
                  "| points | height | width | depth | hull volume | baseline height | baseline width |",
                  "|---:|---:|---:|---:|---:|---:|---:|"]
        for row in timing_rows:
            e, b = row["errors_percent"], (row.get("baseline") or {}).get("errors_percent", {})
            fmt = lambda v: "—" if v is None else f"{v:+.2f}"  # noqa: E731
            lines.append(f"| {row['points']:,} | {fmt(e['plant_height'])} | {fmt(e['plant_width'])} | {fmt(e['plant_depth'])} "
                         f"| {fmt(e['plant_volume'])} | {fmt(b.get('plant_height'))} | {fmt(b.get('plant_width'))} |")
    if acc:
        lines += ["", f"Accuracy over {acc['twins']} twins ({acc['plants']} plants x stages {acc['stages']}, "
                      f"{acc['points']:,} points each, random poses, no hints; ground missed {acc['no_ground']} times; "
                      f"{acc['seconds_per_twin']:.2f} s a twin):", "",
                  "| trait | R² | MAPE | N | baseline R² | baseline MAPE | baseline N | paper R² | paper MAPE % |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        f = lambda v, p: "—" if v is None or not np.isfinite(v) else f"{v:.{p}f}"  # noqa: E731
        for key, row in acc["traits"].items():
            ours, base = row["ours"], row.get("baseline", {})
            paper = PAPER.get(key, {})
            lines.append(f"| {key} | {f(ours['r2'], 4)} | {f(ours['mape'], 2)} % | {ours['n']} | "
                         f"{f(base.get('r2'), 3)} | {f(base.get('mape'), 1)} % | {base.get('n', '—')} | "
                         f"{f(paper.get('r2'), 2)} | {f(paper.get('mape'), 2)} |")
        if "organs" in acc:
            lines += ["", organ_markdown(acc["organs"])]
    return "\n".join(lines)


def organ_markdown(o: dict) -> str:
    """The organ scores of :func:`organ_sweep.summary` as a Markdown table, with the issue's bars."""
    p3 = lambda t: " / ".join(f"{v:.3f}" for v in t)  # noqa: E731
    rows = [
        ("node number exact (share of plants; largest error)", f"{o['node_number_exact'][0]:.0%} (±{o['node_number_exact'][1]})",
         "≥ 90 %, never off by > 1"),
        ("leaf number exact (share of plants; largest error)", f"{o['leaf_number_exact'][0]:.0%} (±{o['leaf_number_exact'][1]})",
         "≥ 90 %"),
        ("leaf number exact against the leaves seen in the cloud (30 points or more)",
         f"{o['leaf_number_exact_seen']:.0%}", "—"),
        ("node precision / recall / F1 at 2 cm", p3(o["node_p_r_f1"]), "F1 ≥ 0.90"),
        ("edge precision / recall / F1", p3(o["edge_p_r_f1"]), "—"),
        ("internode length MAPE (N matched / unmatched)",
         f"{o['internode_mape']:.2f} % ({o['internodes_matched']} / {o['internodes_unmatched']})", "≤ 8 %"),
        ("stem length MAPE", f"{o['stem_length_mape']:.2f} %", "≤ 5 %"),
        ("leaf length MAPE (paired leaves)", f"{o['leaf_length_mape']:.2f} % ({o['leaf_pairs']})", "≤ 10 %"),
        ("leaf area MAPE (paired leaves)", f"{o['leaf_area_mape']:.2f} % ({o['leaf_pairs']})", "≤ 12 %"),
        ("stem IoU (pooled; worst plant)", f"{o['iou_pooled']['stem']:.3f} ({o['iou_min']['stem']:.3f})", "≥ 0.85"),
        ("leaf IoU (pooled; worst plant)", f"{o['iou_pooled']['leaf']:.3f} ({o['iou_min']['leaf']:.3f})", "≥ 0.95"),
    ]
    lines = [f"Organs over the same {o['twins']} twins (nodes matched as TomatoWUR does, within 2 cm):", "",
             "| measure | ours | issue's bar |", "|---|---:|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes and cohort")
    parser.add_argument("--only", choices=["timing", "accuracy"], help="run one section")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.child:  # one size, in its own process
        print(json.dumps(_time_one_size(args.child, args.baseline)))
        return 0

    RESULTS.mkdir(parents=True, exist_ok=True)
    sizes = [100_000, 300_000] if args.quick else [100_000, 1_000_000, 5_000_000]
    timing_rows = []
    if args.only in (None, "timing"):
        for size in sizes:
            command = [sys.executable, __file__, "--child", str(size)] + (["--baseline"] if size <= 1_000_000 else [])
            out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
            timing_rows.append(json.loads(out.strip().splitlines()[-1]))
            print(f"timed {size:,} points", file=sys.stderr)
        (RESULTS / "timing.json").write_text(json.dumps(timing_rows, indent=2))

    acc = None
    if args.only in (None, "accuracy"):
        plants, stages = (2, [1, 4, 7]) if args.quick else (8, list(range(1, 8)))
        acc = accuracy(plants, stages, n_points=200_000, with_baseline=True)
        (RESULTS / "accuracy.json").write_text(json.dumps(acc, indent=2))
    print(markdown(timing_rows, acc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
