"""The digital twin: growth, geometry, exact truth, and the MVS defects of its clouds."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from phenomvs.cloud.io import read_cloud, read_mesh, write_cloud
from phenomvs.labels import Organ
from phenomvs.synth import (
    MVSDefects,
    build_plant,
    make_twin,
    plant_mesh,
    plant_truth,
    sample_cloud,
    stage_params,
    write_twins,
)
from phenomvs.synth.sampling import SurfaceSampler, reconstruction_chance
from phenomvs.synth.visibility import camera_rings, raycasting_scene, view_counts

# The keys of TRAITS.md a truth must carry (plant traits, "beyond the paper", leaves and fruit).
PLANT_KEYS = {
    "plant_height", "plant_width", "plant_depth", "stem_length", "canopy_area", "primary_ratio",
    "secondary_ratio", "internode_lengths", "node_number", "leaf_number", "leaves", "plant_volume",
    "internode_length_mean", "stem_diameters", "bbox_volume", "total_leaf_area", "phyllotaxy_angles",
    "fruit_count", "fruits",
}
LEAF_KEYS = {"id", "node", "length", "width", "area", "insertion_height", "inclination", "azimuth"}
FRUIT_KEYS = {"id", "vertical_diameter", "transverse_diameter", "fruit_shape_index", "fruit_volume", "fruit_area"}
SEEDS = (0, 1)


def _model_and_mesh(stage: int, seed: int):
    model = build_plant(stage_params(stage, np.random.default_rng(seed)))
    return model, plant_mesh(model)


def _distance_to_mesh(mesh, points: np.ndarray) -> np.ndarray:
    scene = raycasting_scene(mesh)
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


@pytest.fixture(scope="module")
def series() -> dict[int, list[dict]]:
    """Truth of stages 1..7 of the same plant, for each seed (no sampling)."""
    out = {}
    for seed in SEEDS:
        out[seed] = [plant_truth(*_model_and_mesh(stage, seed)) for stage in range(1, 8)]
    return out


@pytest.fixture(scope="module")
def fruiting() -> object:
    """A stage-7 twin with the default defects."""
    return make_twin(7, seed=11, n_points=60_000)


@pytest.fixture(scope="module")
def exact_stage5():
    """A stage-5 twin without any defect (points exactly on the mesh, model frame)."""
    return make_twin(5, seed=4, n_points=40_000, defects=MVSDefects.none())


# ------------------------------------------------------------ determinism


def test_same_seed_gives_byte_identical_files(tmp_path):
    first, second = (make_twin(3, seed=5, n_points=20_000) for _ in range(2))
    write_cloud(tmp_path / "a.ply", first.cloud)
    write_cloud(tmp_path / "b.ply", second.cloud)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    assert np.array_equal(first.pose, second.pose)
    assert json.dumps(first.truth) == json.dumps(second.truth)


def test_different_seeds_give_different_plants_and_clouds():
    a, b = make_twin(3, seed=5, n_points=5_000), make_twin(3, seed=6, n_points=5_000)
    assert a.truth["plant_height"] != b.truth["plant_height"]
    assert not np.allclose(a.pose, b.pose)
    assert not np.allclose(a.cloud.points, b.cloud.points)


# ---------------------------------------------------------------- growth


@pytest.mark.parametrize("seed", SEEDS)
def test_stages_grow_monotonically(series, seed):
    truths = series[seed]
    nodes = [t["node_number"] for t in truths]
    heights = [t["plant_height"] for t in truths]
    assert nodes[0] == 3
    assert nodes[-1] >= 20
    assert all(b > a for a, b in zip(nodes, nodes[1:]))
    assert all(b > a for a, b in zip(heights, heights[1:]))
    assert 0.08 <= heights[0] <= 0.12
    assert 1.2 <= heights[-1] <= 1.8
    assert truths[3]["fruit_count"] == 0 and truths[4]["fruit_count"] > 0  # fruit from stage 5 on


def test_one_seed_is_one_plant_at_every_stage():
    """A week later the old organs are where they were: same azimuths, mature internodes unchanged."""
    week5, week6 = (stage_params(stage, np.random.default_rng(3)) for stage in (5, 6))
    old = week5.node_number - 4
    assert [leaf.azimuth for leaf in week5.leaves] == [leaf.azimuth for leaf in week6.leaves[: week5.node_number]]
    assert np.allclose(week5.stem.internodes[:old], week6.stem.internodes[:old], rtol=0.03)


def test_sizes_are_those_of_real_tomato_plants(series):
    mature = series[SEEDS[0]][-1]
    leaf_lengths = [leaf["length"] for leaf in mature["leaves"]]
    assert 0.35 <= max(leaf_lengths) <= 0.6
    assert 0.010 <= mature["stem_diameters"][0] <= 0.017  # near the base
    assert 0.006 <= mature["stem_diameters"][-1] <= 0.009  # near the top
    assert 0.04 <= mature["internode_length_mean"] <= 0.09
    assert 0.5 <= mature["plant_width"] <= 1.1
    for fruit in mature["fruits"]:
        assert 0.02 <= fruit["transverse_diameter"] <= 0.06
        assert 0.75 <= fruit["fruit_shape_index"] <= 1.0
    seedling = series[SEEDS[0]][0]
    assert all(0.02 <= leaf["length"] <= 0.1 for leaf in seedling["leaves"])


def test_mesh_is_fine_but_bounded():
    model, mesh = _model_and_mesh(7, 2)
    assert len(mesh.triangles) < 300_000
    assert set(np.unique(mesh.face_fields["label"])) == {Organ.BACKGROUND, Organ.STEM, Organ.LEAF, Organ.FRUIT,
                                                         Organ.PEDUNCLE}
    assert mesh.triangle_areas().min() > 0.0


def test_closed_surfaces_face_outwards():
    model, mesh = _model_and_mesh(7, 2)
    fruit = model.fruits[0]
    faces = (mesh.face_fields["label"] == Organ.FRUIT) & (mesh.face_fields["instance"] == fruit.id)
    a, b, c = (mesh.vertices[mesh.triangles[faces, i]] - fruit.center for i in range(3))
    signed_volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    exact = 4.0 / 3.0 * np.pi * np.prod(fruit.semi_axes)
    assert 0.97 * exact < signed_volume < exact


# ------------------------------------------------------------------ truth


@pytest.mark.parametrize("stage", [2, 7])
def test_truth_is_consistent(series, stage):
    truth = series[SEEDS[1]][stage - 1]
    assert truth["schema"] == "phenomvs.traits/1" and truth["units"] == "SI"
    assert truth["ground"] == {"normal": [0.0, 0.0, 1.0], "offset": 0.0}
    assert PLANT_KEYS <= truth.keys()
    assert truth["quality"] == {"points": None, "warnings": []}

    h, w, d = truth["plant_height"], truth["plant_width"], truth["plant_depth"]
    assert w >= d > 0
    assert truth["canopy_area"] == pytest.approx(w * d)
    assert truth["primary_ratio"] == pytest.approx(h / w)
    assert truth["secondary_ratio"] == pytest.approx(h / d)
    assert truth["bbox_volume"] == pytest.approx(h * w * d)
    assert 0 < truth["plant_volume"] < truth["bbox_volume"]

    n = truth["node_number"]
    internodes = truth["internode_lengths"]
    assert len(internodes) == len(truth["stem_diameters"]) == n - 1
    assert sum(internodes) == pytest.approx(truth["stem_length"])
    assert truth["internode_length_mean"] == pytest.approx(np.mean(internodes))
    nodes = np.array(truth["twin"]["node_positions"])
    assert nodes.shape == (n, 3)
    assert np.allclose(np.linalg.norm(np.diff(nodes, axis=0), axis=1), internodes)
    assert np.all(np.diff(nodes[:, 2]) > 0)
    assert all(np.diff(truth["stem_diameters"]) <= 0)  # the stem tapers upwards

    leaves = truth["leaves"]
    assert truth["leaf_number"] == len(leaves) == n
    assert [leaf["id"] for leaf in leaves] == list(range(1, n + 1))
    assert [leaf["node"] for leaf in leaves] == list(range(1, n + 1))
    assert truth["total_leaf_area"] == pytest.approx(sum(leaf["area"] for leaf in leaves))
    for leaf, node in zip(leaves, nodes):
        assert LEAF_KEYS <= leaf.keys()
        assert leaf["insertion_height"] == pytest.approx(node[2])
        assert 0 < leaf["area"] < leaf["length"] * leaf["width"]
        assert 0 < leaf["inclination"] < 90 and 0 <= leaf["azimuth"] < 360
    azimuths = np.array([leaf["azimuth"] for leaf in leaves])
    assert np.allclose(truth["phyllotaxy_angles"], np.diff(azimuths) % 360.0)
    # A spiral near the golden angle, of either hand.
    turns = np.minimum(truth["phyllotaxy_angles"], 360.0 - np.array(truth["phyllotaxy_angles"]))
    assert 120 < np.mean(turns) < 155

    fruits = truth["fruits"]
    assert truth["fruit_count"] == len(fruits) == len(truth["twin"]["fruit_centers"])
    assert [fruit["id"] for fruit in fruits] == list(range(1, len(fruits) + 1))
    for fruit in fruits:
        assert FRUIT_KEYS <= fruit.keys()
        assert fruit["fruit_shape_index"] == pytest.approx(fruit["vertical_diameter"] / fruit["transverse_diameter"])


def test_truth_is_measured_on_the_model():
    model, mesh = _model_and_mesh(7, 1)
    truth = plant_truth(model, mesh)
    plant = mesh.face_fields["label"] > 0
    assert truth["plant_height"] == mesh.vertices[np.unique(mesh.triangles[plant])][:, 2].max()
    for fruit, measured in zip(model.fruits, truth["fruits"]):
        faces = (mesh.face_fields["label"] == Organ.FRUIT) & (mesh.face_fields["instance"] == fruit.id)
        local = (mesh.vertices[np.unique(mesh.triangles[faces])] - fruit.center) @ fruit.axes.T
        assert np.ptp(local[:, 2]) == pytest.approx(measured["vertical_diameter"], abs=1e-9)
        assert np.ptp(local[:, 0]) == pytest.approx(measured["transverse_diameter"], abs=1e-9)
        ellipsoid = 4.0 / 3.0 * np.pi * np.prod(fruit.semi_axes)
        assert 0.95 * ellipsoid < measured["fruit_volume"] < ellipsoid
    # Leaf length runs from the stem surface: a bit shorter than the axis from the node plus the midrib.
    for leaf, measured in zip(model.leaves, truth["leaves"]):
        full = leaf.axis.length + leaf.blades[-1].midrib().length
        assert full - 0.012 < measured["length"] < full
    # Young leaves at the top stand more upright than the old ones below.
    inclinations = [leaf["inclination"] for leaf in truth["leaves"]]
    assert np.mean(inclinations[-3:]) < np.mean(inclinations[3:-3])


def test_sampled_height_is_close_to_the_true_one(fruiting):
    cloud = fruiting.cloud_in_model_frame()
    plant = cloud.fields["label"] > 0
    top = cloud.points[plant, 2].max()
    assert abs(top - fruiting.truth["plant_height"]) < 0.006


# ---------------------------------------------------------------- labels


def test_every_point_is_labelled_plausibly(fruiting):
    labels, instances = fruiting.cloud.fields["label"], fruiting.cloud.fields["instance"]
    assert labels.dtype == np.int32 and instances.dtype == np.int32
    assert set(np.unique(labels)) <= {int(organ) for organ in Organ}
    share = np.bincount(labels, minlength=6) / len(labels)
    assert 0.3 < share[Organ.LEAF] < 0.8
    assert 0.01 < share[Organ.STEM] < 0.15
    assert 0.01 < share[Organ.FRUIT] < 0.2
    assert 0.05 < share[Organ.BACKGROUND] < 0.6
    leaf_ids = {leaf["id"] for leaf in fruiting.truth["leaves"]}
    fruit_ids = {fruit["id"] for fruit in fruiting.truth["fruits"]}
    assert set(np.unique(instances[labels == Organ.LEAF])) == leaf_ids
    assert set(np.unique(instances[labels == Organ.FRUIT])) <= fruit_ids
    assert len(set(np.unique(instances[labels == Organ.FRUIT]))) >= 0.8 * len(fruit_ids)
    others = ~np.isin(labels, [Organ.LEAF, Organ.FRUIT])
    assert np.all(instances[others] == 0)


# ------------------------------------------------------------------- pose


def test_pose_is_rigid_and_puts_the_soil_back_at_zero():
    defects = MVSDefects.none().but(random_pose=True)
    rng_a, rng_b = np.random.default_rng(8), np.random.default_rng(8)
    model, mesh = _model_and_mesh(3, 8)
    posed, pose = sample_cloud(mesh, 20_000, rng_a, defects)
    plain, identity = sample_cloud(mesh, 20_000, rng_b, MVSDefects.none())
    rotation = pose[:3, :3]
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    assert np.allclose(rotation.T @ rotation, np.eye(3))
    assert np.all(np.abs(pose[:3, 3]) <= defects.max_translation)
    assert np.array_equal(pose[3], [0, 0, 0, 1]) and np.array_equal(identity, np.eye(4))
    back = posed.transformed(np.linalg.inv(pose))
    assert np.allclose(back.points, plain.points, atol=1e-9)
    assert np.abs(back.points[back.fields["label"] > 0, 2]).min() < 0.01  # the stem stands on z = 0
    soil = (back.fields["label"] == 0) & (np.abs(back.points[:, 2]) < 1e-9)
    assert soil.sum() > 1000


def test_soil_is_at_zero_in_a_noisy_posed_cloud(fruiting):
    cloud = fruiting.cloud_in_model_frame()
    background = cloud.points[cloud.fields["label"] == 0]
    near_ground = background[np.abs(background[:, 2]) < 0.005]
    assert len(near_ground) > 0.1 * len(background)
    assert abs(np.median(near_ground[:, 2])) < 3e-4


# ---------------------------------------------------------------- defects


def test_without_defects_the_points_lie_on_the_mesh(exact_stage5):
    twin = exact_stage5
    assert np.array_equal(twin.pose, np.eye(4))
    assert len(twin.cloud) == 40_000
    assert _distance_to_mesh(twin.mesh, twin.cloud.points).max() < 1e-6


@pytest.mark.parametrize("tangential", [0.0, 0.3])
def test_noise_has_the_configured_sigma(exact_stage5, tangential):
    sigma = 0.001
    defects = MVSDefects.none().but(noise_sigma=sigma, noise_tangential=tangential)
    cloud, _ = sample_cloud(exact_stage5.mesh, 20_000, np.random.default_rng(2), defects)
    distance = _distance_to_mesh(exact_stage5.mesh, cloud.points)
    assert 0.9 * sigma < np.sqrt(np.mean(distance**2)) < 1.15 * sigma
    assert np.mean(distance) == pytest.approx(np.sqrt(2.0 / np.pi) * sigma, rel=0.15)


def test_occlusion_hides_the_inner_stem_more_than_the_leaf_tops():
    model, mesh = _model_and_mesh(7, 0)
    rng = np.random.default_rng(1)
    defects = MVSDefects()
    sample = SurfaceSampler(mesh).sample(60_000, rng)
    cameras = camera_rings(mesh.vertices.min(axis=0), mesh.vertices.max(axis=0), defects.cameras,
                           defects.camera_elevations, defects.camera_distance, rng)
    views = view_counts(raycasting_scene(mesh), sample.points, sample.normals,
                        mesh.face_fields["two_sided"][sample.faces].astype(bool), cameras)
    chance = reconstruction_chance(views, defects)
    labels, z = mesh.face_fields["label"][sample.faces], sample.points[:, 2]
    height = z[labels > 0].max()
    inner_stem = (labels == Organ.STEM) & (z > 0.2 * height) & (z < 0.7 * height)
    leaf_tops = (labels == Organ.LEAF) & (z > 0.85 * height)
    assert (views < defects.min_views).mean() > 0.005  # some surface is hidden from every camera
    assert chance[inner_stem].mean() < chance[leaf_tops].mean() - 0.02


def test_occlusion_drops_the_surfaces_no_camera_can_see(exact_stage5):
    """Petioles and peduncles start inside the stem; only an occlusion-free sample has points there."""
    model, mesh = exact_stage5.model, exact_stage5.mesh
    stem = model.stem
    axis = stem.axis.resampled(1e-3)
    tree = cKDTree(axis.points)

    def inside_stem(cloud):
        branches = cloud.points[np.isin(cloud.fields["label"], [Organ.LEAF, Organ.PEDUNCLE])]
        distance, nearest = tree.query(branches)
        return int((distance < 0.8 * stem.radius_at(axis.arc[nearest])).sum())

    occluded, _ = sample_cloud(mesh, 200_000, np.random.default_rng(3), MVSDefects.none().but(occlusion=True))
    clear, _ = sample_cloud(mesh, 200_000, np.random.default_rng(3), MVSDefects.none())
    assert inside_stem(clear) > 20
    assert inside_stem(occluded) == 0


def test_outliers_come_in_the_configured_fraction(exact_stage5):
    defects = MVSDefects.none().but(outlier_fraction=0.01, cluster_fraction=0.004)
    cloud, _ = sample_cloud(exact_stage5.mesh, 20_000, np.random.default_rng(4), defects)
    off_surface = _distance_to_mesh(exact_stage5.mesh, cloud.points) > 1e-4
    assert off_surface.mean() == pytest.approx(0.014, abs=0.001)
    assert np.all(cloud.fields["label"][off_surface] == Organ.BACKGROUND)
    assert np.all(cloud.fields["instance"][off_surface] == 0)


def test_density_varies_smoothly_but_the_count_is_exact(exact_stage5):
    """Point counts in 5 cm cells, over those of a uniform sample: flat without the density field, not with it."""
    mesh = exact_stage5.mesh

    def cell_counts(defects, seed):
        cloud, _ = sample_cloud(mesh, 100_000, np.random.default_rng(seed), defects)
        assert len(cloud) == 100_000
        cells = np.floor(cloud.points / 0.05).astype(np.int64)
        return {tuple(cell): count for cell, count in zip(*np.unique(cells, axis=0, return_counts=True))}

    reference = cell_counts(MVSDefects.none(), 1)
    busy = [cell for cell, count in reference.items() if count >= 400]

    def spread(counts):
        return np.std([counts.get(cell, 0) / reference[cell] for cell in busy])

    assert spread(cell_counts(MVSDefects.none(), 2)) < 0.1  # Poisson noise only
    assert spread(cell_counts(MVSDefects.none().but(density_variation=0.4), 2)) > 0.2


# ------------------------------------------------------------------ files


def test_write_twins_writes_readable_files(tmp_path):
    paths = write_twins(tmp_path, plants=2, stage=2, seed=1, n_points=5_000)
    assert [p.name for p in paths] == [
        "plant_000.ply", "plant_000_mesh.ply", "plant_000_truth.json",
        "plant_001.ply", "plant_001_mesh.ply", "plant_001_truth.json",
    ]
    clouds = [read_cloud(tmp_path / f"plant_{i:03d}.ply") for i in range(2)]
    for cloud in clouds:
        assert len(cloud) == 5_000 and cloud.colors is not None
        assert {"label", "instance"} <= cloud.fields.keys()
    mesh = read_mesh(tmp_path / "plant_000_mesh.ply")
    assert {"label", "instance", "two_sided"} <= mesh.face_fields.keys()
    truths = [json.loads((tmp_path / f"plant_{i:03d}_truth.json").read_text()) for i in range(2)]
    for truth in truths:
        assert truth["schema"] == "phenomvs.traits/1" and truth["twin"]["stage"] == 2
        assert np.asarray(truth["twin"]["pose"]).shape == (4, 4)
    assert truths[0]["twin"]["seed"] != truths[1]["twin"]["seed"]
    # The truth file remakes its plant.
    again = make_twin(2, truths[1]["twin"]["seed"], n_points=5_000)
    assert again.truth["plant_height"] == truths[1]["plant_height"]
    assert np.allclose(again.cloud.points, clouds[1].points, atol=1e-5)
