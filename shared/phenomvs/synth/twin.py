"""A digital twin end to end: plant, mesh, truth and cloud, and the files the CLI writes."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phenomvs.cloud.io import write_cloud, write_mesh
from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.synth.defects import MVSDefects
from phenomvs.synth.growth import stage_params
from phenomvs.synth.meshing import plant_mesh
from phenomvs.synth.plant import PlantModel, build_plant
from phenomvs.synth.sampling import sample_cloud
from phenomvs.synth.truth import plant_truth


@dataclass(frozen=True)
class Twin:
    """One twin plant.

    Attributes
    ----------
    model : the plant's geometry (model frame: z up, soil at z = 0)
    mesh : its labelled mesh, model frame
    truth : its true traits (TRAITS.md result shape, plus ``twin``, whose
        ``pose`` is the list form of :attr:`pose`)
    cloud : the sampled MVS-like cloud, in the cloud frame
    pose : (4, 4) rigid transform from the model frame to the cloud frame
    """

    model: PlantModel
    mesh: TriangleMesh
    truth: dict
    cloud: PointCloud
    pose: np.ndarray

    def cloud_in_model_frame(self) -> PointCloud:
        """The cloud moved back by the inverse pose (soil at z = 0 again)."""
        return self.cloud.transformed(np.linalg.inv(self.pose))


def make_twin(stage: int, seed: int, n_points: int = 200_000, defects: MVSDefects = MVSDefects()) -> Twin:
    """Grow, mesh, measure and sample one plant; the same (stage, seed) gives the same twin.

    The plant and the sampling draw from two independent streams of
    ``seed``, so one seed is one plant at every stage and every sampling.
    """
    plant_rng, sampling_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    model = build_plant(stage_params(stage, plant_rng))
    mesh = plant_mesh(model)
    truth = plant_truth(model, mesh, seed=seed)
    cloud, pose = sample_cloud(mesh, n_points, sampling_rng, defects)
    truth["twin"]["pose"] = pose.tolist()
    return Twin(model=model, mesh=mesh, truth=truth, cloud=cloud, pose=pose)


def plant_seed(seed: int, index: int) -> int:
    """The seed of plant ``index`` of a batch made with ``seed``: independent streams for each plant."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def write_twins(out_dir: str | Path, plants: int, stage: int, seed: int, n_points: int = 200_000) -> list[Path]:
    """Write ``plants`` twins at ``stage`` into ``out_dir``; returns the paths written.

    For each plant i: ``plant_{i:03d}.ply`` (the cloud in its random pose:
    binary PLY with colours, ``label``, ``instance``), ``plant_{i:03d}_mesh.ply``
    (the mesh in the model frame, ``label``, ``instance`` and ``two_sided``
    as face properties) and ``plant_{i:03d}_truth.json`` (the true traits;
    ``twin.pose`` maps the model frame to the cloud's, ``twin.seed`` remakes
    the plant with :func:`make_twin`).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for index in range(plants):
        twin = make_twin(stage, plant_seed(seed, index), n_points=n_points)
        stem = f"plant_{index:03d}"
        written.append(write_cloud(out_dir / f"{stem}.ply", twin.cloud))
        written.append(write_mesh(out_dir / f"{stem}_mesh.ply", twin.mesh))
        truth_path = out_dir / f"{stem}_truth.json"
        truth_path.write_text(json.dumps(twin.truth, indent=1) + "\n")
        written.append(truth_path)
    return written
