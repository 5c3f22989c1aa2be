"""Digital twins of tomato plants: parametric geometry, labelled meshes, exact traits, MVS-like clouds.

The flow, one module each::

    growth.stage_params(stage, rng) -> PlantParams        what the plant is (params)
    plant.build_plant(params)       -> PlantModel         its geometry (plant)
    meshing.plant_mesh(model)       -> TriangleMesh       labelled, coloured mesh (meshing, colors)
    truth.plant_truth(model, mesh)  -> dict               exact traits, TRAITS.md shape (truth)
    sampling.sample_cloud(mesh, n, rng, defects)          MVS-like cloud and its pose
                                                          (sampling, visibility, defects)
    twin.make_twin / twin.write_twins                     all of it, in memory or as files

Model frame: metres, z up, soil surface (or slab top) z = 0, the stem's
base at the origin. Clouds come in a random pose; ``pose`` maps the model
frame to the cloud frame.
"""

from phenomvs.synth.defects import MVSDefects
from phenomvs.synth.growth import STAGES, develop, draw_genotype, stage_params
from phenomvs.synth.meshing import plant_mesh
from phenomvs.synth.params import (
    FruitParams,
    LeafletParams,
    LeafParams,
    PlantParams,
    PotParams,
    SlabParams,
    StemParams,
    TrussParams,
)
from phenomvs.synth.plant import PlantModel, build_plant
from phenomvs.synth.sampling import sample_cloud
from phenomvs.synth.truth import plant_truth
from phenomvs.synth.twin import Twin, make_twin, plant_seed, write_twins

__all__ = [
    "STAGES",
    "FruitParams",
    "LeafParams",
    "LeafletParams",
    "MVSDefects",
    "PlantModel",
    "PlantParams",
    "PotParams",
    "SlabParams",
    "StemParams",
    "TrussParams",
    "Twin",
    "build_plant",
    "develop",
    "draw_genotype",
    "make_twin",
    "plant_mesh",
    "plant_seed",
    "plant_truth",
    "sample_cloud",
    "stage_params",
    "write_twins",
]
