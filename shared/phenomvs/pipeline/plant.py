"""From a metric plant cloud in any pose to its trait result: clean, ground, isolate, traits.

Each stage is a plain function of arrays; :func:`measure_plant` runs them in
order, times them and reports progress through an optional callback
``progress(stage_name, fraction_done)``. Later stages (segmentation,
skeleton, nodes, leaves, fruit) slot in after ``isolate``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from phenomvs.cloud.filters import check_metric, drop_far_points, drop_non_finite
from phenomvs.cloud.ground import GroundOptions, GroundPlane, find_ground, ground_alignment, up_alignment
from phenomvs.cloud.isolate import IsolationOptions, IsolationReport, isolate_plant
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.labels import plant_mask
from phenomvs.traits.plant import plant_traits
from phenomvs.traits.result import build_result

#: The stages of :func:`measure_plant`, in order, named by what they produce.
STAGES = ("clean", "ground", "isolate", "traits")

#: Fewest plant points worth measuring.
MIN_PLANT_POINTS = 10

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class MeasureOptions:
    """Options of :func:`measure_plant`.

    ``up``: the gravity direction's opposite in the input frame, or ``None``
    to find it from the ground; ``labels_field``: a per-point field of
    organ classes (:mod:`phenomvs.labels`) that says which points are plant,
    replacing automatic isolation.
    """

    up: tuple[float, float, float] | None = None
    labels_field: str | None = None
    ground: GroundOptions = GroundOptions()
    isolation: IsolationOptions = IsolationOptions()


@dataclass
class PlantMeasurement:
    """What :func:`measure_plant` gives back.

    ``result`` is the TRAITS.md result object; ``plant`` the plant's points
    in the gravity frame; ``transform`` the 4x4 map from the input frame to
    that frame; ``timings`` seconds per stage.
    """

    result: dict
    plant: PointCloud
    transform: np.ndarray
    ground: GroundPlane | None
    isolation: IsolationReport | None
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

    # traits
    traits = plant_traits(plant.points, ground_found=ground is not None)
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
    return PlantMeasurement(result, plant, transform, ground, isolation, timings)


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
