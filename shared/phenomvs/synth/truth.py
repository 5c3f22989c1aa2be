"""Exact ground truth of a twin, measured on the model and its mesh (never on sampled points).

:func:`plant_truth` returns a trait result in the shape of TRAITS.md
(``schema: phenomvs.traits/1``, SI units, ground plane z = 0) with every trait
that file defines, plus a ``twin`` block. How each value is taken:

=========================  ====================================================
plant_height               highest vertex of the plant organs (pot, soil, slab excluded)
plant_width, plant_depth   minimum-area rectangle of the plant vertices' xy
plant_volume               convex hull of the plant vertices
stem_length                sum of ``internode_lengths``
internode_lengths          distances between adjacent nodes (node = where a
                           petiole's axis meets the stem axis; the stem base is
                           not a node, so n nodes give n - 1 internodes)
stem_diameters             2 x stem radius at the arc midpoint of each internode
leaves[].length            arc length along petiole and rachis from the stem's
                           surface to the terminal leaflet's base, plus its midrib
leaves[].width             second-largest extent of the oriented box of the
                           leaf's vertices (petiole, rachis and blades)
leaves[].area              one-sided area of its leaflet blades; petiole and
                           rachis do not count
leaves[].insertion_height  z of its node (on the stem axis)
leaves[].inclination       angle between the chord of the leaf axis' first 5 cm
                           from the stem surface and the stem axis' tangent at
                           the node (pointing up)
leaves[].azimuth           direction of that chord's xy projection, from +x
                           counter-clockwise, [0, 360)
phyllotaxy_angles          azimuth of leaf k + 1 minus leaf k, wrapped to [0, 360)
fruits[].vertical/...      semi-axes of the fruit's ellipsoid (the mesh has
                           vertices at the poles and on the widest diameter)
fruits[].fruit_volume      convex hull of its mesh vertices
fruits[].fruit_area        area of its closed mesh
=========================  ====================================================

The ``twin`` block carries what later stages may compare against: stage,
seed, node positions (model frame, bottom up), the stem's base and tip,
the leaf tips and the fruit centres.
"""

from __future__ import annotations

import numpy as np

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.geometry import convex_hull_volume, min_area_rectangle, oriented_box_extents
from phenomvs.labels import Organ, plant_mask
from phenomvs.synth.plant import FruitGeometry, LeafGeometry, PlantModel

SCHEMA = "phenomvs.traits/1"


def plant_truth(model: PlantModel, mesh: TriangleMesh, *, seed: int | None = None) -> dict:
    """The true traits of ``model`` (whose mesh is ``mesh``), as a TRAITS.md result dict."""
    labels = mesh.face_fields["label"]
    areas = mesh.triangle_areas()
    plant_vertices = _face_vertices(mesh, plant_mask(labels))
    height = float(plant_vertices[:, 2].max())
    footprint = min_area_rectangle(plant_vertices[:, :2])
    width, depth = footprint.width, footprint.depth

    nodes = model.stem.nodes
    internodes = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    middles = 0.5 * (model.stem.node_arcs[1:] + model.stem.node_arcs[:-1])
    leaves = [_leaf_truth(leaf, model, mesh, areas) for leaf in model.leaves]
    azimuths = np.array([leaf["azimuth"] for leaf in leaves])
    fruits = [_fruit_truth(fruit, mesh, areas) for fruit in model.fruits]

    return {
        "schema": SCHEMA,
        "units": "SI",
        "ground": {"normal": [0.0, 0.0, 1.0], "offset": 0.0},
        "plant_height": height,
        "plant_width": width,
        "plant_depth": depth,
        "canopy_area": width * depth,
        "primary_ratio": height / width,
        "secondary_ratio": height / depth,
        "plant_volume": convex_hull_volume(plant_vertices),
        "bbox_volume": height * width * depth,
        "stem_length": float(internodes.sum()),
        "node_number": len(nodes),
        "internode_lengths": internodes.tolist(),
        "internode_length_mean": float(internodes.mean()) if len(internodes) else None,
        "stem_diameters": (2.0 * model.stem.radius_at(middles)).tolist(),
        "leaf_number": len(leaves),
        "leaves": leaves,
        "total_leaf_area": float(sum(leaf["area"] for leaf in leaves)),
        "phyllotaxy_angles": (np.diff(azimuths) % 360.0).tolist(),
        "fruit_count": len(fruits),
        "fruits": fruits,
        "quality": {"points": None, "warnings": []},
        "twin": {
            "stage": model.params.stage,
            "seed": seed,
            "support": type(model.support).__name__.removesuffix("Params").lower(),
            "node_positions": nodes.tolist(),
            "stem_base": model.stem.axis.start.tolist(),
            "stem_tip": model.stem.axis.end.tolist(),
            "leaf_tips": [leaf.tip.tolist() for leaf in model.leaves],
            "fruit_centers": [fruit.center.tolist() for fruit in model.fruits],
        },
    }


def _leaf_truth(leaf: LeafGeometry, model: PlantModel, mesh: TriangleMesh, areas: np.ndarray) -> dict:
    labels, instances = mesh.face_fields["label"], mesh.face_fields["instance"]
    own = (labels == Organ.LEAF) & (instances == leaf.id)
    blades = own & (mesh.face_fields["two_sided"] == 1)
    node_arc = model.stem.node_arcs[leaf.node - 1]
    stem_tangent = model.stem.tangent_at(node_arc)
    chord = leaf.base_chord()
    cosine = chord @ stem_tangent / np.linalg.norm(chord)
    return {
        "id": leaf.id,
        "node": leaf.node,
        "length": leaf.length,
        "width": float(oriented_box_extents(_face_vertices(mesh, own))[1]),
        "area": float(areas[blades].sum()),
        "insertion_height": float(model.stem.axis.at(node_arc)[2]),
        "inclination": float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))),
        "azimuth": float(np.degrees(np.arctan2(chord[1], chord[0])) % 360.0),
    }


def _fruit_truth(fruit: FruitGeometry, mesh: TriangleMesh, areas: np.ndarray) -> dict:
    own = (mesh.face_fields["label"] == Organ.FRUIT) & (mesh.face_fields["instance"] == fruit.id)
    vertical, transverse = fruit.vertical_diameter, fruit.transverse_diameter
    return {
        "id": fruit.id,
        "vertical_diameter": vertical,
        "transverse_diameter": transverse,
        "fruit_shape_index": vertical / transverse,
        "fruit_volume": convex_hull_volume(_face_vertices(mesh, own)),
        "fruit_area": float(areas[own].sum()),
    }


def _face_vertices(mesh: TriangleMesh, faces: np.ndarray) -> np.ndarray:
    """(V, 3) the vertices used by the faces picked by a boolean mask."""
    return mesh.vertices[np.unique(mesh.triangles[faces])]
