"""The files a plant measurement is written as (``phenomvs traits --out`` and the service's traits stage)."""

from __future__ import annotations

from pathlib import Path

from phenomvs.pipeline.plant import PlantMeasurement

#: File name → (artifact kind, media type) of every file :func:`write_plant_outputs` may write.
PLANT_OUTPUTS: dict[str, tuple[str, str]] = {
    "plant.ply": ("plant_cloud", "application/octet-stream"),
    "traits.json": ("traits", "application/json"),
    "skeleton.json": ("skeleton", "application/json"),
    "skeleton.ply": ("skeleton_lines", "application/octet-stream"),
    "plant.png": ("preview", "image/png"),
}


def write_plant_outputs(out: Path, measurement: PlantMeasurement) -> list[Path]:
    """Write the labelled plant (gravity frame), the result, the stem skeleton (JSON, PLY lines) and a picture.

    Returns the paths written, in the order of :data:`PLANT_OUTPUTS`.
    """
    from phenomvs.cloud.io import write_cloud, write_lines
    from phenomvs.labels import LABEL_FIELD
    from phenomvs.picture import plant_picture
    from phenomvs.report import dumps

    out.mkdir(parents=True, exist_ok=True)
    plant, stem, result = measurement.plant, measurement.stem, measurement.result
    write_cloud(out / "plant.ply", plant)
    (out / "traits.json").write_text(dumps(result) + "\n")
    axis = None if stem is None or stem.axis is None else stem.axis.points
    nodes = None if stem is None else stem.nodes
    if stem is not None:
        skeleton = {"stem_axis": [] if axis is None else axis, "nodes": nodes,
                    "skeleton": None if stem.skeleton is None else stem.skeleton.as_dict()}
        (out / "skeleton.json").write_text(dumps(skeleton) + "\n")
        if stem.skeleton is not None:
            write_lines(out / "skeleton.ply", stem.skeleton.nodes, stem.skeleton.edges)
    plant_picture(out / "plant.png", plant.points, plant.fields.get(LABEL_FIELD), stem_axis=axis, nodes=nodes,
                  title=f"height {result['plant_height']:.3f} m, {result.get('node_number') or 0} nodes")
    return [out / name for name in PLANT_OUTPUTS if (out / name).exists()]
