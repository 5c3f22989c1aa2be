"""Fruit traits on twin fruit pairs: accuracy beside the 3DPhenoMVS paper, registration success, time per fruit.

    .venv/bin/python bench/bench_fruit.py              # 40 twin fruits, two captures each
    .venv/bin/python bench/bench_fruit.py --fruits 8   # a smoke run

Each twin fruit (transverse diameter 20-80 mm, shape index 0.7-1.3, green to red, pedicle on 70 %)
is captured twice on a textured table (pedicle up, pedicle to the front), sampled like multi-view
stereo (occlusion at the contact, uneven density, 0.1-0.3 mm noise, outliers, random pose). It is
measured from both captures (B registered onto A automatically) and from A alone (underside
completed from symmetry), against the exact truth of its body mesh. A registration succeeds when
it raises no error and the median distance of B's registered fruit points to the true body is
under 0.5 mm (noise alone gives 0.1-0.2 mm): a pose can be "fit" and wrong, this checks it against
the truth. Writes bench/results/fruit.json and prints Markdown for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from phenomvs.cloud.register import RegistrationError
from phenomvs.evaluate import mape, r2
from phenomvs.fruit import measure_fruit
from phenomvs.synth.fruit import PART_BODY, make_fruit_twin

RESULTS = Path(__file__).resolve().parent / "results"
TRAITS = ("transverse_diameter", "vertical_diameter", "fruit_shape_index", "fruit_volume", "fruit_area")
#: The paper's fruit accuracy (Agronomy 2022, 12, 1865): R², MAPE %; "-" where it reports none.
PAPER = {"transverse_diameter": (0.93, 2.69), "vertical_diameter": (0.72, 14.19)}
BARS = {"transverse_diameter": 2.0, "vertical_diameter": 3.0, "fruit_volume": 5.0}
SUCCESS_DISTANCE = 0.0005
#: The issue's bar: registration succeeds on at least this share of the pairs, %.
REGISTRATION_BAR = 95.0


def run(fruits: int, seed: int) -> dict:
    rows = []
    for index in range(fruits):
        twin = make_fruit_twin(int(np.random.SeedSequence([seed, index]).generate_state(1)[0]))
        row = {"index": index, "truth": {k: twin.truth[k] for k in TRAITS}}
        start = time.perf_counter()
        try:
            both = measure_fruit(twin.captures["A"].cloud, twin.captures["B"].cloud)
        except RegistrationError as exc:
            both = None
            row["error"] = str(exc)
        row["seconds_two"] = time.perf_counter() - start
        start = time.perf_counter()
        single = measure_fruit(twin.captures["A"].cloud)
        row["seconds_single"] = time.perf_counter() - start
        row["single"] = {k: single.result[k] for k in TRAITS}
        if both is not None:
            row["two"] = {k: both.result[k] for k in TRAITS}
            row["registration"] = both.result["registration"]
            row["surface_distance"] = _surface_distance(twin, both)
        row["success"] = both is not None and row["surface_distance"] < SUCCESS_DISTANCE
        rows.append(row)
        print(f"fruit {index:2d}: TD {1000 * twin.truth['transverse_diameter']:.1f} mm, "
              f"registration {'ok' if row['success'] else 'FAILED'} "
              f"({1000 * row.get('surface_distance', float('nan')):.2f} mm), {row['seconds_two']:.1f} s", flush=True)
    return {"fruits": fruits, "seed": seed, "rows": rows}


def _surface_distance(twin, measurement) -> float:
    """Median distance (m) of capture B's fruit points, moved by the registration, to the true body."""
    capture_b = twin.captures["B"].cloud
    moved_pose = measurement.to_fruit_b
    body = capture_b.points[capture_b.fields["part"] == PART_BODY]
    moved = body @ moved_pose[:3, :3].T + moved_pose[:3, 3]
    to_frame = measurement.to_fruit @ twin.captures["A"].pose
    return float(np.median(distance_to_mesh(twin.mesh, to_frame, moved)))


def distance_to_mesh(mesh, transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (N,) of points to the surface of ``mesh`` moved by ``transform`` (Open3D ray casting)."""
    import open3d as o3d

    from phenomvs.cloud.mesh import TriangleMesh
    from phenomvs.synth.visibility import raycasting_scene

    moved = TriangleMesh(vertices=mesh.vertices @ transform[:3, :3].T + transform[:3, 3], triangles=mesh.triangles)
    scene = raycasting_scene(moved)
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def summarise(report: dict) -> str:
    rows = report["rows"]
    succeeded = sum(r["success"] for r in rows)
    rate = 100.0 * succeeded / max(len(rows), 1)
    verdict = "met" if rate >= REGISTRATION_BAR else "NOT met"
    lines = [f"Twin fruits: {report['fruits']} (seed {report['seed']}), two captures each; registration succeeded "
             f"on {succeeded}/{len(rows)} pairs, {rate:.1f} % (bar ≥ {REGISTRATION_BAR:g} %: {verdict}; a success: "
             f"median distance of B's points to the true body < {1000 * SUCCESS_DISTANCE:.1f} mm).", "",
             "| trait | paper R² | paper MAPE % | two captures R² | MAPE % | A only (symmetry) R² | MAPE % | bar |",
             "|---|---|---|---|---|---|---|---|"]
    for trait in TRAITS:
        cells = []
        for mode in ("two", "single"):
            pairs = [(r["truth"][trait], r[mode][trait]) for r in rows if mode in r and r[mode][trait] is not None]
            truth, measured = (np.array(v) for v in zip(*pairs))
            cells += [f"{r2(truth, measured):.3f}", f"{mape(truth, measured):.2f}"]
        paper = PAPER.get(trait, ("-", "-"))
        bar = f"≤ {BARS[trait]:g} %" if trait in BARS else "-"
        lines.append(f"| {trait} | {paper[0]} | {paper[1]} | " + " | ".join(cells) + f" | {bar} |")
    two = [r["seconds_two"] for r in rows]
    single = [r["seconds_single"] for r in rows]
    lines += ["", f"Time per fruit: two captures {np.median(two):.1f} s median ({np.max(two):.1f} s max), "
                  f"one capture {np.median(single):.1f} s median; fitness of the registrations "
                  f"{np.median([r['registration']['fitness'] for r in rows if 'registration' in r]):.2f} median."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fruits", type=int, default=40)
    parser.add_argument("--seed", type=int, default=2022)
    args = parser.parse_args()
    report = run(args.fruits, args.seed)
    report["registration_rate"] = 100.0 * sum(r["success"] for r in report["rows"]) / max(len(report["rows"]), 1)
    report["registration_bar"] = REGISTRATION_BAR
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fruit.json").write_text(json.dumps(report, indent=1) + "\n")
    print()
    print(summarise(report))


if __name__ == "__main__":
    main()
