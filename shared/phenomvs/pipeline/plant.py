"""From a metric plant cloud in any pose to its trait result.

Stages, each a plain function of arrays: ``clean`` (non-finite and far-off
points, a metric check) → ``ground`` (the plane and the gravity frame) →
``isolate`` (the plant alone) → ``segment`` (stem, leaf and fruit labels
and instances: automatic, or the user's) → ``stem`` (skeleton, nodes,
internodes, diameters) → ``leaves`` (per-leaf traits) → ``traits`` (the
result object). :func:`measure_plant` runs them in order, times them and
reports progress through an optional callback ``progress(stage, fraction)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from phenomvs.cloud.filters import check_metric, drop_far_points, drop_non_finite, thin_indices
from phenomvs.cloud.ground import GroundOptions, GroundPlane, find_ground, ground_alignment, up_alignment
from phenomvs.cloud.isolate import IsolationOptions, IsolationReport, isolate_plant
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.fruit.plant import fruits_on_plant
from phenomvs.labels import INSTANCE_FIELD, LABEL_FIELD, Organ, plant_mask
from phenomvs.segment import SegmentOptions, segment_plant
from phenomvs.segment.instances import instances_from_labels
from phenomvs.traits.leaves import fruit_count, leaf_traits
from phenomvs.traits.plant import plant_traits
from phenomvs.traits.result import build_result
from phenomvs.traits.stem import StemResult, stem_traits

#: The stages of :func:`measure_plant`, in order, named by what they produce.
STAGES = ("clean", "ground", "isolate", "segment", "stem", "leaves", "traits")

#: Fewest plant points worth measuring.
MIN_PLANT_POINTS = 10

#: Keys of each fruit in the result's ``fruits`` list.
FRUIT_KEYS = ("id", "vertical_diameter", "transverse_diameter", "fruit_shape_index", "partial")

#: Most points the organ stages (stem, leaves) work on.
ORGAN_POINTS = 60_000

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class MeasureOptions:
    """Options of :func:`measure_plant`.

    ``up``: the gravity direction's opposite in the input frame, or ``None``
    to find it from the ground; ``labels_field``: a per-point field of
    organ classes (:mod:`phenomvs.labels`) that says which points are plant
    and which organ, replacing automatic isolation and segmentation (leaf
    and fruit instances come from the ``instance`` field when the cloud has
    one); ``organs``: run the organ stages (segment, stem, leaves), or stop
    at plant-level traits; ``skeleton_method``: see :mod:`phenomvs.skeleton`.
    """

    up: tuple[float, float, float] | None = None
    labels_field: str | None = None
    organs: bool = True
    skeleton_method: str = "levelset"
    ground: GroundOptions = GroundOptions()
    isolation: IsolationOptions = IsolationOptions()
    segment: SegmentOptions = SegmentOptions()


@dataclass
class PlantMeasurement:
    """What :func:`measure_plant` gives back.

    ``result`` is the TRAITS.md result object; ``plant`` the plant's points
    in the gravity frame, with ``label`` and ``instance`` fields once
    segmented; ``transform`` the 4x4 map from the input frame to that frame;
    ``stem`` the main stem (axis, nodes, skeleton) when measured;
    ``timings`` seconds per stage.
    """

    result: dict
    plant: PointCloud
    transform: np.ndarray
    ground: GroundPlane | None
    isolation: IsolationReport | None
    stem: StemResult | None = None
    timings: dict[str, float] = field(default_factory=dict)


def measure_plant(cloud: PointCloud, options: MeasureOptions = MeasureOptions(), progress: Progress | None = None) -> PlantMeasurement:
    """Run every stage on ``cloud`` (metres, any pose) and return the measurement."""
    timings: dict[str, float] = {}
    warnings: list[str] = []
    report = progress or (lambda stage, done: None)
    clock = time.perf_counter()

    def finish(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = now - clock
        clock = now
        report(stage, (STAGES.index(stage) + 1) / len(STAGES))

    # clean
    input_points = len(cloud)
    cloud, non_finite = drop_non_finite(cloud)
    if non_finite:
        warnings.append(f"dropped {non_finite} points with NaN or infinite coordinates")
    if len(cloud) < MIN_PLANT_POINTS:
        raise EmptyCloudError(f"the cloud has {len(cloud)} finite points; at least {MIN_PLANT_POINTS} are needed")
    cloud, far = drop_far_points(cloud)
    if far:
        warnings.append(f"dropped {far} points lying far from the rest of the cloud")
    check_metric(cloud)
    labelled_plant = _labelled_plant(cloud, options.labels_field)
    up = None if options.up is None else _unit(options.up)
    finish("clean")

    # ground
    ground = find_ground(cloud.points, up=up, plant=labelled_plant, options=options.ground)
    if ground is not None:
        transform = ground_alignment(ground)
    elif up is not None:
        transform = up_alignment(up)
        warnings.append("ground: no ground plane found; height measured from the lowest plant point")
    else:
        transform = np.eye(4)
        warnings.append("ground: no ground plane found; assumed the cloud's +z is up and measured height "
                        "from the lowest plant point (give --up to set the direction)")
    aligned = cloud.transformed(transform)
    finish("ground")

    # isolate
    isolation = None
    if labelled_plant is not None:
        is_plant = labelled_plant
    else:
        is_plant, isolation = isolate_plant(
            aligned.points, aligned.colors, ground_found=ground is not None,
            ground_rms=0.0 if ground is None else ground.inlier_rms, options=options.isolation,
        )
    if is_plant.sum() < MIN_PLANT_POINTS:
        found = int(is_plant.sum())
        if labelled_plant is not None:
            raise PhenoMVSError(f"field {options.labels_field!r} marks {found} plant points (codes > 0); "
                                f"at least {MIN_PLANT_POINTS} are needed")
        where = "stand above the ground" if ground is not None else "hang together"
        raise PhenoMVSError(f"no plant found: {found} points {where}")
    plant = aligned.select(is_plant)
    if ground is None:  # TRAITS.md: without ground, z = 0 is the lowest plant point
        lift = np.eye(4)
        lift[2, 3] = -plant.points[:, 2].min()
        plant, transform = plant.transformed(lift), lift @ transform
    finish("isolate")

    # segment, stem, leaves
    organ_traits: dict = {}
    stem = None
    if options.organs:
        plant = _segment(plant, labelled_plant is not None, options)
        finish("segment")
        stem, organ_traits = _organ_traits(plant, options, warnings, finish)
    else:
        for stage in ("segment", "stem", "leaves"):
            finish(stage)

    # traits
    traits = plant_traits(plant.points, ground_found=ground is not None)
    traits.update(organ_traits)
    result = build_result(
        traits,
        ground=None if ground is None else ground.as_dict(),
        points=len(plant),
        warnings=warnings,
        extra={"alignment": {"transform": np.round(transform, 9).tolist()}},
    )
    result["quality"].update({"input_points": input_points, "non_finite_points": non_finite})
    if isolation is not None:
        result["quality"]["isolation"] = {
            "below_ground_clearance": isolation.below_clearance,
            "detached_or_outliers": isolation.detached,
            "pot_or_tray": isolation.ground_furniture,
            "voxel_size": round(isolation.voxel_size, 6),
        }
        result["quality"]["warnings"].extend(f"isolate: {note}" for note in isolation.notes)
    finish("traits")
    return PlantMeasurement(result, plant, transform, ground, isolation, stem, timings)


def _segment(plant: PointCloud, labelled: bool, options: MeasureOptions) -> PointCloud:
    """The plant with per-point ``label`` and ``instance``: the user's, or the automatic segmentation's."""
    fields = dict(plant.fields)
    if labelled:
        label = np.asarray(fields[options.labels_field]).astype(np.int32)
        instance = fields.get(INSTANCE_FIELD)
        if instance is None or options.labels_field == INSTANCE_FIELD:
            instance = instances_from_labels(plant.points, label)
        fields[LABEL_FIELD], fields[INSTANCE_FIELD] = label, np.asarray(instance).astype(np.int32)
    else:
        segmentation = segment_plant(plant.points, plant.colors, options.segment)
        fields[LABEL_FIELD], fields[INSTANCE_FIELD] = segmentation.label, segmentation.instance
    return PointCloud(plant.points, colors=plant.colors, normals=plant.normals, fields=fields)


def _organ_traits(plant: PointCloud, options: MeasureOptions, warnings: list[str], finish) -> tuple[StemResult | None, dict]:
    """Stem, leaf and fruit traits of a segmented plant; what cannot be measured gets a reason.

    Each fruit's diameters come from its visible side (``partial``: the far side is not seen).

    Organs are measured on at most ``ORGAN_POINTS`` points, thinned on a
    voxel grid: a few points per square centimetre of leaf are plenty, and
    the leaf-area meshing costs grow with the count.
    """
    thin = plant if len(plant) <= ORGAN_POINTS else plant.select(thin_indices(plant.points, ORGAN_POINTS, voxel=0.001))
    label, instance = thin.fields[LABEL_FIELD], thin.fields[INSTANCE_FIELD]
    stem = stem_traits(thin.points, label, instance, skeleton_method=options.skeleton_method)
    warnings.extend(f"stem: {w}" for w in stem.warnings)
    traits: dict = {"fruit_count": fruit_count(label, instance),
                    "fruits": [{key: fruit[key] for key in FRUIT_KEYS}
                               for fruit in fruits_on_plant(thin.points, label, instance)]}
    if stem.node_number > 0:
        traits.update({key: getattr(stem, key) for key in
                       ("node_number", "internode_lengths", "internode_length_mean", "stem_length", "stem_diameters")})
    else:
        reason = "; ".join(stem.warnings) or "no node found on the main stem"
        for key in ("node_number", "internode_lengths", "internode_length_mean", "stem_length", "stem_diameters"):
            traits[f"_{key}_reason"] = reason
    finish("stem")
    if (label == Organ.LEAF).any():
        leaves = leaf_traits(thin.points, label, instance, stem)
        warnings.extend(f"leaves: {w}" for w in leaves.pop("warnings"))
        traits.update(leaves)
    else:
        for key in ("leaf_number", "leaves", "total_leaf_area", "phyllotaxy_angles"):
            traits[f"_{key}_reason"] = "no leaf points"
    finish("leaves")
    return stem, traits


def _labelled_plant(cloud: PointCloud, field_name: str | None) -> np.ndarray | None:
    if field_name is None:
        return None
    if field_name not in cloud.fields:
        known = ", ".join(sorted(cloud.fields)) or "none"
        raise PhenoMVSError(f"the cloud has no per-point field {field_name!r} (fields: {known})")
    labels = cloud.fields[field_name]
    if not np.issubdtype(labels.dtype, np.number):
        raise PhenoMVSError(f"field {field_name!r} is not numeric")
    return plant_mask(labels)


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(vector)
    if vector.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise PhenoMVSError(f"up must be a non-zero 3-vector, got {vector.tolist()}")
    return vector / norm
