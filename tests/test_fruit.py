"""Fruit traits from twin captures on a table: accuracy against the twin's exact truth, bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from phenomvs.cloud import PointCloud
from phenomvs.cloud.io import read_cloud, write_cloud
from phenomvs.cloud.register import RegistrationError, write_pairs
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.fruit import FROM_A, FRUIT_SCHEMA, FRUIT_TRAIT_KEYS, measure_fruit
from phenomvs.fruit.captures import register_captures
from phenomvs.fruit.isolate import MIN_SOLIDITY, isolate_fruit, top_view_bodies
from phenomvs.fruit.measure import prepare_capture
from phenomvs.fruit.table import find_table
from phenomvs.synth.fruit import PART_BODY, PART_TABLE, CaptureOptions, FruitParams, make_fruit_twin

SMALL = CaptureOptions(fruit_points=5000, table_points=2500, cameras=24)
SEEDS = (101, 102, 103)


def relative_error(result: dict, truth: dict, key: str) -> float:
    return abs(result[key] - truth[key]) / truth[key]


def registered_surface_distance(twin, measurement, given: tuple[str, str] = ("A", "B")) -> np.ndarray:
    """Distances (N,) m of the body points of twin capture B, moved by the registration into the
    fruit frame, to the twin's true body placed there through capture A.

    ``given``: the order the captures were given in; the measurement's ``to_fruit`` is the frame
    of the first cloud given, ``to_fruit_b`` of the second.
    """
    import open3d as o3d

    from phenomvs.cloud.mesh import TriangleMesh
    from phenomvs.synth.visibility import raycasting_scene

    pose_of = dict(zip(given, (measurement.to_fruit, measurement.to_fruit_b)))
    cloud = twin.captures["B"].cloud
    body = cloud.points[cloud.fields["part"] == PART_BODY]
    moved = body @ pose_of["B"][:3, :3].T + pose_of["B"][:3, 3]
    # The true body in the fruit frame: fruit-model frame -> capture A -> fruit frame.
    to_frame = pose_of["A"] @ twin.captures["A"].pose
    surface = TriangleMesh(vertices=twin.mesh.vertices @ to_frame[:3, :3].T + to_frame[:3, 3],
                           triangles=twin.mesh.triangles)
    return raycasting_scene(surface).compute_distance(o3d.core.Tensor(moved.astype(np.float32))).numpy()


@pytest.fixture(scope="module")
def twins():
    return {seed: make_fruit_twin(seed, options=SMALL) for seed in SEEDS}


@pytest.fixture(scope="module")
def two_capture_results(twins):
    return {seed: measure_fruit(t.captures["A"].cloud, t.captures["B"].cloud) for seed, t in twins.items()}


def test_twin_truth_is_a_closed_fruit(twins):
    for twin in twins.values():
        truth = twin.truth
        assert 0.018 < truth["transverse_diameter"] < 0.085 and 0.6 < truth["fruit_shape_index"] < 1.4
        # The body is nearly convex: its hull holds a little more than it encloses, never less.
        assert truth["enclosed_volume"] <= truth["fruit_volume"] < 1.03 * truth["enclosed_volume"]
        parts = twin.captures["A"].cloud.fields["part"]
        assert (parts == PART_TABLE).mean() > 0.2


def test_two_captures_meet_the_bars(twins, two_capture_results):
    for seed, measurement in two_capture_results.items():
        truth, result = twins[seed].truth, measurement.result
        assert result["schema"] == FRUIT_SCHEMA and result["captures"] == 2
        assert all(key in result for key in FRUIT_TRAIT_KEYS)
        assert relative_error(result, truth, "transverse_diameter") < 0.02, seed
        assert relative_error(result, truth, "vertical_diameter") < 0.03, seed
        assert relative_error(result, truth, "fruit_volume") < 0.05, seed
        assert relative_error(result, truth, "fruit_area") < 0.05, seed
        assert result["fruit_shape_index"] == pytest.approx(result["vertical_diameter"] / result["transverse_diameter"])
        assert result["registration"]["fitness"] > 0.5
        assert result["registration"]["method"] in ("fruit-poses+icp", "fpfh-ransac+icp")
        assert result["capture_order"] == "as given"
        assert not any(w.startswith("captures") for w in result["quality"]["warnings"])
        axes = result["ellipsoid"]["axes"]
        assert axes[2] == pytest.approx(truth["vertical_diameter"], rel=0.1)


def test_registered_capture_lies_on_the_true_surface(twins, two_capture_results):
    """B's fruit, moved by the registration into the fruit frame, lies on the twin's true body."""
    for seed, measurement in two_capture_results.items():
        distance = registered_surface_distance(twins[seed], measurement)
        assert np.median(distance) < 0.0004, seed  # noise is 0.1-0.3 mm; a misregistration shows in mm


def test_captures_in_the_wrong_order_are_swapped(twins):
    """B given first: its table would give the fruit's width as the vertical diameter (39 % off on
    seed 102); the pedicle, or the outline of a fruit lying on its side, shows the order."""
    for seed in SEEDS:
        twin = twins[seed]
        measurement = measure_fruit(twin.captures["B"].cloud, twin.captures["A"].cloud)
        result, truth = measurement.result, twin.truth
        assert result["capture_order"] == "swapped", seed
        assert any(w.startswith("captures:") and "swapped" in w for w in result["quality"]["warnings"])
        assert relative_error(result, truth, "vertical_diameter") < 0.03, seed
        assert relative_error(result, truth, "transverse_diameter") < 0.02, seed
        assert relative_error(result, truth, "fruit_volume") < 0.05, seed
        # The frames stay those of the clouds as given: B, the first, lands on the true body
        # placed through A, the second.
        assert np.median(registered_surface_distance(twin, measurement, given=("B", "A"))) < 0.0004, seed
    # No pedicle to tell: the plum's outline, long lying on its side, round standing up, does.
    plum = make_fruit_twin(31, params=FruitParams(transverse=0.045, shape_index=0.75, pedicle_length=0.0),
                           options=SMALL)
    result = measure_fruit(plum.captures["B"].cloud, plum.captures["A"].cloud).result
    assert result["capture_order"] == "swapped"
    assert relative_error(result, plum.truth, "vertical_diameter") < 0.03
    result = measure_fruit(plum.captures["A"].cloud, plum.captures["B"].cloud).result
    assert result["capture_order"] == "as given"
    assert not any(w.startswith("captures") for w in result["quality"]["warnings"])
    # Round and without a pedicle, the order cannot be told: it is said, with both heights.
    round_fruit = make_fruit_twin(32, params=FruitParams(transverse=0.04, shape_index=0.92, pedicle_length=0.0),
                                  options=SMALL)
    for first, second in (("A", "B"), ("B", "A")):
        result = measure_fruit(round_fruit.captures[first].cloud, round_fruit.captures[second].cloud).result
        assert result["capture_order"] == "as given"
        assert any("could not be checked" in w for w in result["quality"]["warnings"]), first
    # One capture, lying on its side: the vertical diameter would be its width, so it is said.
    single = measure_fruit(plum.captures["B"].cloud).result
    assert any("lying on its side" in w for w in single["quality"]["warnings"])
    upright = measure_fruit(plum.captures["A"].cloud).result
    assert not any("lying on its side" in w for w in upright["quality"]["warnings"])


def test_single_capture_completed_from_symmetry(twins):
    for seed, twin in twins.items():
        measurement = measure_fruit(twin.captures["A"].cloud)
        result, truth = measurement.result, twin.truth
        assert result["captures"] == 1 and result["registration"] is None
        assert result["completion"]["method"] == "symmetry" and result["completion"]["points"] > 0
        assert relative_error(result, truth, "transverse_diameter") < 0.02, seed
        assert relative_error(result, truth, "vertical_diameter") < 0.03, seed
        assert relative_error(result, truth, "fruit_volume") < 0.05, seed
        # Without the completion the hull misses the underside: the completion must bring it closer.
        bare = measure_fruit(twin.captures["A"].cloud, options=_no_completion())
        assert abs(bare.result["fruit_volume"] - truth["fruit_volume"]) >= abs(result["fruit_volume"] -
                                                                                truth["fruit_volume"]) - 1e-9


def _no_completion():
    from phenomvs.fruit import FruitOptions

    return FruitOptions(complete=False)


def test_pedicle_found_where_there_is_one():
    params = FruitParams(transverse=0.05, shape_index=1.0, dip_depth=0.05, pedicle_length=0.012,
                         pedicle_radius=0.0015, ripeness=0.2)
    twin = make_fruit_twin(7, params=params, options=SMALL, poses=("A",))
    result = measure_fruit(twin.captures["A"].cloud).result
    assert result["pedicle"] is not None
    assert result["pedicle"]["length"] == pytest.approx(0.012, abs=0.004)
    assert np.hypot(*result["pedicle"]["base"][:2]) < 0.004  # on the fruit's axis
    # The pedicle is not the fruit: the vertical diameter is the body's.
    assert relative_error(result, twin.truth, "vertical_diameter") < 0.03
    bare = make_fruit_twin(7, params=FruitParams(transverse=0.05, shape_index=1.0, pedicle_length=0.0),
                           options=SMALL, poses=("A",))
    result = measure_fruit(bare.captures["A"].cloud).result
    assert result["pedicle"] is None and any(w.startswith("pedicle") for w in result["quality"]["warnings"])


def test_green_fruit_on_green_table():
    """Colour is a hint only: a green fruit on a green mat is isolated by its shape."""
    params = FruitParams(transverse=0.04, shape_index=0.9, ripeness=0.0, pedicle_length=0.0)
    twin = make_fruit_twin(11, params=params, options=SMALL, poses=("A",))
    cloud = twin.captures["A"].cloud
    table = cloud.fields["part"] == PART_TABLE
    colors = cloud.colors.copy()
    colors[table] = np.array([0.32, 0.56, 0.18]) * np.random.default_rng(0).uniform(0.9, 1.1, (table.sum(), 1))
    result = measure_fruit(PointCloud(cloud.points, colors=colors)).result
    assert relative_error(result, twin.truth, "transverse_diameter") < 0.02


def test_pairs_replace_the_automatic_registration(twins):
    twin = twins[SEEDS[0]]
    capture_a, capture_b = twin.captures["A"], twin.captures["B"]
    b_to_a = capture_a.pose @ np.linalg.inv(capture_b.pose)
    body = np.flatnonzero(capture_b.cloud.fields["part"] == 1)
    picks = capture_b.cloud.points[body[[0, len(body) // 3, 2 * len(body) // 3, -1]]]
    pairs = np.stack([picks, picks @ b_to_a[:3, :3].T + b_to_a[:3, 3]], axis=1)
    measurement = measure_fruit(capture_a.cloud, capture_b.cloud, pairs=pairs)
    assert measurement.result["registration"]["method"] == "pairs+icp"
    assert measurement.result["registration"]["pairs_rmse"] < 0.001
    assert relative_error(measurement.result, twin.truth, "fruit_volume") < 0.05
    with pytest.raises(PhenoMVSError, match="both clouds"):
        measure_fruit(capture_a.cloud, pairs=pairs)


def test_captures_of_different_fruits_do_not_register():
    small = make_fruit_twin(21, params=FruitParams(transverse=0.025, shape_index=1.25, pedicle_length=0.0),
                            options=SMALL, poses=("A",))
    large = make_fruit_twin(22, params=FruitParams(transverse=0.075, shape_index=0.75, pedicle_length=0.0),
                            options=SMALL, poses=("B",))
    with pytest.raises(RegistrationError, match="--pairs"):
        measure_fruit(small.captures["A"].cloud, large.captures["B"].cloud)


def test_bad_input(twins):
    twin = twins[SEEDS[1]]
    cloud = twin.captures["A"].cloud
    parts = cloud.fields["part"]
    with pytest.raises(EmptyCloudError):
        measure_fruit(PointCloud(np.zeros((0, 3))))
    with pytest.raises(EmptyCloudError):
        measure_fruit(PointCloud(np.full((1000, 3), np.nan)))
    with pytest.raises(PhenoMVSError, match="no table"):
        measure_fruit(cloud.select((parts == 1) | (parts == 2) | (parts == 3)))
    with pytest.raises(PhenoMVSError, match="not in metres"):
        measure_fruit(PointCloud(cloud.points * 1000.0, colors=cloud.colors))
    # Two fruits on one table: the capture's fruit, and a copy of it moved along the table.
    table_up = twin.captures["A"].table_normal
    along = np.cross(table_up, [1.0, 0.0, 0.0] if abs(table_up[0]) < 0.9 else [0.0, 1.0, 0.0])
    along /= np.linalg.norm(along)
    fruit = cloud.points[parts == 1]
    shift = along * 1.5 * twin.truth["transverse_diameter"]
    scene = PointCloud(np.vstack([cloud.points, fruit + shift]))
    with pytest.raises(PhenoMVSError, match="two fruit-sized objects"):
        measure_fruit(scene)
    # Two fruits touching make one connected piece: a copy at one transverse diameter (touching)
    # or a little more (the noise bridges the gap), and a half-size fruit beside it, its centre
    # lowered to rest on the table.
    for step in (1.0, 1.05):
        scene = PointCloud(np.vstack([cloud.points, fruit + along * step * twin.truth["transverse_diameter"]]))
        with pytest.raises(PhenoMVSError, match="two fruits touch"):
            measure_fruit(scene)
    centre = fruit.mean(axis=0)
    half = ((fruit - centre) * 0.5 + centre + along * 0.75 * twin.truth["transverse_diameter"]
            - table_up * 0.25 * twin.truth["vertical_diameter"])
    with pytest.raises(PhenoMVSError, match="two fruits touch"):
        measure_fruit(PointCloud(np.vstack([cloud.points, half])))
    with pytest.raises(PhenoMVSError, match="nothing stands on the table"):
        measure_fruit(cloud.select(parts == PART_TABLE))
    # No plane at all: a ball's surface, 200 mm across.
    ball = np.random.default_rng(0).normal(size=(20000, 3))
    ball *= 0.1 / np.linalg.norm(ball, axis=1, keepdims=True)
    with pytest.raises(PhenoMVSError, match="no table plane found .the largest plane holds"):
        measure_fruit(PointCloud(ball))


def test_single_fruits_raise_no_touching_alarm():
    """One fruit is one body seen from above, in both poses: round to plum, with and without a
    pedicle (lying sideways in B, it sticks out of the outline), small to large."""
    extremes = [FruitParams(transverse=td, shape_index=si, squareness=2.6, shoulder=0.06, dip_depth=0.08,
                            dip_width=0.35, lobe_amplitude=0.03, ovality=0.04, pedicle_length=0.015,
                            pedicle_radius=0.002)
                for td, si in ((0.02, 0.7), (0.02, 1.3), (0.08, 0.7), (0.08, 1.3))]
    cohort = [make_fruit_twin(int(np.random.SeedSequence([66, i]).generate_state(1)[0]), options=SMALL)
              for i in range(10)] + [make_fruit_twin(900 + i, params=p, options=SMALL) for i, p in enumerate(extremes)]
    solidities = []
    for twin in cohort:
        for pose in ("A", "B"):
            cloud = twin.captures[pose].cloud
            fruit = isolate_fruit(cloud.points, find_table(cloud.points), cloud.colors)  # raises on an alarm
            assert np.isin(cloud.fields["part"][fruit.indices], [PART_BODY, 2, 3]).mean() > 0.95  # the fruit
            assert fruit.top_view.bodies == 1
            solidities.append(fruit.top_view.solidity)
    # Not just under the bar: a margin (0.96-0.98 measured; two touching fruits give 0.90 or less).
    assert min(solidities) > MIN_SOLIDITY + 0.015


def test_top_view_of_two_round_bodies():
    """Two discs side by side are two bodies (apart by a neck) or one pinched body (overlapping)."""
    rng = np.random.default_rng(1)
    disc = rng.uniform(-1, 1, (20000, 2))
    disc = 0.02 * disc[np.hypot(*disc.T) < 1]
    one = top_view_bodies(disc, 0.001)
    assert one.bodies == 1 and one.solidity > 0.97
    touching = top_view_bodies(np.vstack([disc, disc + [0.04, 0.0]]), 0.001)
    assert touching.second_share > 0.9 or touching.solidity < MIN_SOLIDITY
    overlapping = top_view_bodies(np.vstack([disc, disc + [0.036, 0.0]]), 0.001)
    assert overlapping.bodies == 1 and overlapping.solidity < MIN_SOLIDITY


def test_registration_reports_the_candidate_that_won(twins):
    twin = twins[SEEDS[0]]
    fixed = prepare_capture(twin.captures["A"].cloud).points
    moving = prepare_capture(twin.captures["B"].cloud).points
    # No pose grid: the feature match is the only candidate, and is what the result names.
    features_only = register_captures(moving, fixed, spins=0, min_fitness=0.0)
    assert features_only.method == "fpfh-ransac+icp"
    assert register_captures(moving, fixed).method in ("fruit-poses+icp", "fpfh-ransac+icp")


@pytest.mark.slow
def test_registration_succeeds_on_95_percent_of_pairs():
    """The issue's bar on a small cohort of the bench's twins (bench/bench_fruit.py runs 40): a
    registration succeeds when it raises nothing and B's fruit lands on the true body (median
    distance under 0.5 mm; noise alone gives 0.1-0.2 mm). At ten pairs, 95 % means all of them."""
    outcomes = []
    for index in range(10):
        twin = make_fruit_twin(int(np.random.SeedSequence([606, index]).generate_state(1)[0]))
        try:
            measurement = measure_fruit(twin.captures["A"].cloud, twin.captures["B"].cloud)
        except RegistrationError:
            outcomes.append(float("inf"))
            continue
        outcomes.append(float(np.median(registered_surface_distance(twin, measurement))))
    success = np.array(outcomes) < 0.0005
    assert success.mean() >= 0.95, [f"{1000 * d:.2f} mm" for d in outcomes]


def test_fruit_cli(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "phenomvs", "synth-fruit", tmp_path, "--fruits", "1", "--seed", "5",
                           "--points", "4000"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    truth = json.loads((tmp_path / "fruit_000_truth.json").read_text())
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "phenomvs", "fruit", tmp_path / "fruit_000_A.ply",
                           tmp_path / "fruit_000_B.ply", "--json", "--out", out],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert abs(result["transverse_diameter"] - truth["transverse_diameter"]) < 0.02 * truth["transverse_diameter"]
    assert json.loads((out / "fruit.json").read_text())["vertical_diameter"] == result["vertical_diameter"]
    fruit = read_cloud(out / "fruit.ply")
    assert fruit.points[fruit.fields["origin"] == FROM_A][:, 2].min() > -0.002  # table at z = 0
    assert (out / "fruit.png").stat().st_size > 10_000 and (out / "fruit_mesh.ply").exists()

    pairs = tmp_path / "pairs.txt"
    write_pairs(pairs, np.zeros((2, 6)))
    proc = subprocess.run([sys.executable, "-m", "phenomvs", "fruit", tmp_path / "fruit_000_A.ply",
                           tmp_path / "fruit_000_B.ply", "--pairs", pairs], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "at least 3" in proc.stderr
    write_cloud(tmp_path / "mm.ply", PointCloud(read_cloud(tmp_path / "fruit_000_A.ply").points * 1000))
    proc = subprocess.run([sys.executable, "-m", "phenomvs", "fruit", tmp_path / "mm.ply"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 1 and "not in metres" in proc.stderr
