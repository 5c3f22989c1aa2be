"""The files a fruit measurement is written as (``phenomvs fruit --out`` and the service's fruit stage)."""

from __future__ import annotations

from pathlib import Path

from phenomvs.fruit.measure import FruitMeasurement


def write_fruit_outputs(out: Path, measurement: FruitMeasurement) -> list[Path]:
    """Write ``fruit.ply`` (fruit frame, per-point ``origin``: 0 capture A, 1 B, 2 completion), ``fruit_mesh.ply``
    (the closed mesh of ``fruit_area``), ``fruit.json`` (the result) and ``fruit.png``; returns the paths written."""
    from phenomvs.cloud.io import write_cloud, write_mesh
    from phenomvs.cloud.pointcloud import PointCloud
    from phenomvs.fruit.picture import fruit_picture
    from phenomvs.report import dumps

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_cloud(out / "fruit.ply", PointCloud(measurement.points, colors=measurement.colors,
                                                         fields={"origin": measurement.origin.astype("int32")}))]
    if measurement.mesh is not None:
        written.append(write_mesh(out / "fruit_mesh.ply", measurement.mesh))
    (out / "fruit.json").write_text(dumps(measurement.result) + "\n")
    fruit_picture(out / "fruit.png", measurement)
    return [*written, out / "fruit.json", out / "fruit.png"]
